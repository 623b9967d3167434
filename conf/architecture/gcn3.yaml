# @package _global_
# Three GCN layers of 64 (model=gcn, the fast path; = model=pyg model.conv=GCNConv model.layers=3).
defaults:
  - override /model: gcn
architecture: gcn3
model:
  gcn_channels: [64, 64, 64]
