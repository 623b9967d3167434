# @package _global_
# Two GCN layers of 64 (model=gcn, the fast path; = model=pyg model.conv=GCNConv model.layers=2).
defaults:
  - override /model: gcn
architecture: gcn2
model:
  gcn_channels: [64, 64]
