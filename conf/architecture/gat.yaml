# @package _global_
# GAT: one GATConv layer, 4 attention heads of 16 (concatenated: 64), in place of the paper's GCN layer.
defaults:
  - override /model: pyg
architecture: gat
model:
  conv: GATConv
  layers: 1
  heads: 4
