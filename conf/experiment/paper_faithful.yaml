# @package _global_
# The paper's training recipe read literally: Adam with lr 1e-4, one episode per update,
# plain REINFORCE (no baseline). Usage: python -m keys_rl.train +experiment=paper_faithful
# Much slower per episode than the tuned defaults (one env step per goal for a single episode).
train:
  batch_size: 1
  lr: 1.0e-4
  lr_schedule: constant
algo:
  baseline: none
