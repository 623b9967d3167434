# @package _global_
# GIN: one GINConv layer (sum aggregation, MLP d -> 64 -> 64), in place of the paper's GCN layer.
defaults:
  - override /model: pyg
architecture: gin
model:
  conv: GINConv
  layers: 1
