# @package _global_
# Heterogeneous GraphSAGE: one SAGEConv layer per edge type (pose-pose, pose->landmark, landmark->pose,
# torch_geometric.nn.to_hetero), so poses and landmarks get their own weights. Compare with `sage`.
defaults:
  - override /model: pyg
architecture: hetero_sage
model:
  conv: SAGEConv
  layers: 1
  hetero: true
