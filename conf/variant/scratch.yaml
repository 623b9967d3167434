# @package _global_
# Agent variant "no pre-training" (the paper's column of that name): random initial weights.
variant: scratch
pretrained: null
model:
  target_blind: false
