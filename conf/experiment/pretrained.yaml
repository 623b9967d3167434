# @package _global_
# Start from the proxy-task pre-trained network (paper: "with pre-training").
#   python -m keys_rl.train +experiment=pretrained
# `auto` = outputs/pretrained/<vectors>_<ontology>_<architecture>_<world>_seed<pretrain_seed>/policy.pt,
# pre-trained first (like python -m keys_rl.pretrain, with this run's env/vocab/model and the
# proxy settings below) if it is missing. All training seeds share it unless pretrain_seed
# is set per run (e.g. pretrain_seed='${seed}').
defaults:
  - /proxy: paper
pretrained: auto
pretrain_seed: 0
# Fine-tuning from the pre-trained network: an entropy bonus (scratch runs: 0). Without it the
# pre-trained agents fit the one training environment and do worse on unseen_env after 50k
# episodes (5 seeds, env 0: 0.951 / 2.02 vs 0.963 / 1.95 with it and proxy.steps=3000;
# README "Pre-training with the proxy task").
loss:
  entropy_coeff: 0.01
