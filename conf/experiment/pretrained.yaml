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
