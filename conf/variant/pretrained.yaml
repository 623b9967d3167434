# @package _global_
# Agent variant "with pre-training": starts from the proxy-task network (experiment/pretrained:
# pretrained=auto, pre-trained once per vectors/architecture/world and shared by all seeds).
defaults:
  - /experiment/pretrained
  - _self_
variant: pretrained
model:
  target_blind: false
