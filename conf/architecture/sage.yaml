# @package _global_
# GraphSAGE: one SAGEConv layer of 64 (mean aggregation, root weight), in place of the paper's GCN layer.
defaults:
  - override /model: pyg
architecture: sage
model:
  conv: SAGEConv
  layers: 1
