# @package _global_
# +experiment=history with the gated node features (model.history_gate, keys_rl/nn/gcn.py): the word vector of
# every checked landmark (seen from a visited pose, so it holds no target) is zeroed, so the GCN scores the map
# without what is already ruled out, the structure of the exact oracle's posterior. docs/results.md measures it.
#
#   python -m keys_rl.train +experiment=history_gate seed=0
defaults:
  - history
  - _self_
model:
  history_gate: true
