# @package _global_
# Training regime of the paper: the environment id's fixed map layout, targets re-spawned
# every episode. Evaluation: `train` = this layout, `unseen_env` / `unseen_classes` = held-out ids.
layouts: fixed
env:
  fresh_layouts: false
