# @package _global_
# A generalist policy for maps of real homes: a fresh map layout every episode (layouts=fresh) across
# 1000 environment ids, i.e. 1000 hidden spawn models P, so that the policy learns where things live in
# any house (the ontology's spawn rules) instead of one house. Measured on the held-out ids
# (env.unseen_ids, never trained on) and on map files (docs/real_maps_slam.md). The checkpoint shipped as
# keys_rl/data/generalist.pt, which `python -m keys_rl.query` uses when no --checkpoint is given, is:
#
#   python -m keys_rl.train +experiment=generalist
#   python -m keys_rl.query --map examples/apartment.json --all-targets --checkpoint outputs/generalist/policy.pt
defaults:
  - /layouts: fresh
  - _self_

threads: 1
env:
  id: 0                   # not used for training (train_ids); kept outside the held-out range
  train_ids:
    start: 0
    count: 1000           # ids 0..999; row b's k-th episode plays id (b + k * batch_size) % 1000
train:
  episodes: 100000
log:
  every: 5000
eval:
  env_sets: [train, unseen_env, unseen_classes]
  baselines: [random, oracle]
run_dir: outputs/generalist
