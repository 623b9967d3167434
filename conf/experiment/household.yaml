# @package _global_
# The household world (conf/ontology/household.yaml: 10 room types, 52 furniture classes, 241 objects),
# with fold 0 of 5 of its objects held out (`household@fold0of5`: trained on 192 objects, unseen_classes
# evaluates the other 49). A fresh layout every episode across 1000 hidden spawn models (ids 0..999) on
# maps of 250 poses, as the generalist: the policy learns where things live in any house, and every
# evaluation set plays houses it never trained in. The k-fold study over all five folds, with the
# baselines and the hedged policy on the same episodes, is scripts/household_folds.py (docs/household.md).
#
#   python -m keys_rl.train +experiment=household                       # fold 0 held out
#   python -m keys_rl.train +experiment=household env.ontology=household@fold3of5 model.target_blind=true
defaults:
  - /layouts: fresh
  - _self_

threads: 1
env:
  ontology: household@fold0of5
  id: 0                   # not used for training (train_ids); outside the held-out range
  train_ids:
    start: 0
    count: 1000
  world:
    num_poses: 250
    landmarks_min: 25
    landmarks_max: 125
train:
  episodes: 50000
log:
  every: 2000
eval:
  env_sets: [unseen_env, unseen_classes]
  baselines: [random, oracle, oracle_prior]
run_dir: outputs/household
