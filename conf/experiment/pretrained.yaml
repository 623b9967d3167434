# @package _global_
# Start from the proxy-task pre-trained network (paper: "with pre-training").
#   python -m keys_rl.train +experiment=pretrained
# `auto` = outputs/pretrained/<vectors>_<ontology>_<architecture>_<world>_seed<pretrain_seed>_proxy<steps>-<hash>/policy.pt,
# pre-trained first (like python -m keys_rl.pretrain, with this run's env/vocab/model and the
# proxy settings below) if it is missing. All training seeds share it unless pretrain_seed
# is set per run (e.g. pretrain_seed='${seed}').
defaults:
  - /proxy: paper        # the paper's recipe; `proxy=fast_transfer` pre-trains ~16x faster and fine-tunes alike
                         # (docs/pretraining.md)
pretrained: auto
pretrain_seed: 0
# Fine-tuning from the pre-trained network: an entropy bonus (scratch runs: 0). unseen_env after
# 50k episodes, env 0, with it and proxy=paper (3000 steps) vs without (1500 steps): 0.963 / 1.95 vs
# 0.951 / 2.03 on seeds 0-4 (the seeds it was chosen on), 0.954 / 1.99 vs 0.951 / 1.98 on
# seeds 5-9 (README "Pre-training with the proxy task").
algo:
  entropy_coeff: 0.01
