# @package _global_
# The paper's network: one Kipf GCN layer of 64 (model=gcn, the fast path; the same function as
# model=pyg model.conv=GCNConv model.layers=1, tests/test_pyg.py). Used by +experiment=architectures.
defaults:
  - override /model: gcn
architecture: gcn1
model:
  gcn_channels: [64]
