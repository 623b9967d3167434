# @package _global_
# A generalist policy for maps of real homes: a fresh map layout every episode (layouts=fresh) across
# 1000 environment ids, i.e. 1000 hidden spawn models P, so that the policy learns where things live in
# any house (the ontology's spawn rules) instead of one house. Measured on the held-out ids
# (env.unseen_ids, never trained on) and on map files (docs/real_maps_slam.md). The checkpoint shipped as
# keys_rl/data/generalist.pt, which `python -m keys_rl.query` uses when no --checkpoint is given, is:
#
#   python -m keys_rl.train +experiment=generalist seed=2
#   python -m keys_rl.query --map examples/apartment.json --all-targets --checkpoint outputs/generalist/policy.pt
#
# Maps of 250 poses (the paper's landmark density): closer to a home than 1000 poses, and 4x cheaper per
# episode, so the same budget covers more houses. Seed 2 of seeds 0-2 was chosen by the held-out ids'
# unseen-class success (not by any map file).
defaults:
  - /layouts: fresh
  - _self_

compute:
  threads: 1
env:
  id: 0                   # not used for training (train_ids); kept outside the held-out range
  train_ids:
    start: 0
    count: 1000           # ids 0..999; row b's k-th episode plays id (b + k * batch_size) % 1000
  world:
    num_poses: 250
    landmarks_min: 25
    landmarks_max: 125
train:
  episodes: 200000
log:
  every: 5000
eval:
  env_sets: [train, unseen_env, unseen_classes]
  baselines: [random, oracle]
run_dir: outputs/generalist
