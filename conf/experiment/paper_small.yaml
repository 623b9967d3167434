# @package _global_
# The paper's protocol at a size that runs here: 4 environments x 3 seeds x 3 variants = 36
# agents of 4,000 training episodes, 500 evaluation episodes per set (unseen sets: the paper's
# 100 held-out maps x 5 targets), same baselines on the same episodes, 500 proxy pre-training
# steps (kept apart from the full-size pre-trained network). Measured: 10 min wall for the sweep on
# 2 shared cores (523 CPU-s), 7 s for the report; re-running the finished sweep skips all 36 runs (24 s):
#
#   python -m keys_rl.train -m +experiment=paper_small hydra/launcher=joblib
#   python -m keys_rl.report outputs/sweeps/paper_small
defaults:
  - paper
  - _self_

train:
  episodes: 4000
log:
  every: 250
eval:
  episodes: 500
proxy:
  steps: 500              # shorter proxy pre-training (shared by the pretrained variant's runs)
pretrained_dir: outputs/pretrained_small   # not the full-size network's location

hydra:
  sweep:
    dir: outputs/sweeps/paper_small
  sweeper:
    params:
      env.id: range(0,4)
      seed: range(0,3)
