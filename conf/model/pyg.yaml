# A policy network built from PyTorch Geometric layers (keys_rl.nn.PyGPolicyNet): `layers` graph layers of
# `conv`, the target embedded through the same layers (as a node without neighbours, minus the layers' bias
# terms: the paper's relu(y_target Theta) for GCNConv), concatenation, the paper's MLP head.
#   python -m keys_rl.train model=pyg model.conv=GATConv model.heads=4
#   python -m keys_rl.train model=pyg model.conv=SAGEConv model.hetero=true
# model=pyg model.conv=GCNConv model.layers=1 is the paper's network (model=gcn, the fast path): same weights, same logits.
name: pyg
conv: GCNConv           # GCNConv | GraphConv | SAGEConv | GATConv | GATv2Conv | GINConv | TransformerConv (torch_geometric.nn)
layers: 1               # graph layers, each followed by a ReLU
channels: 64            # output size of every graph layer
heads: 1                # attention heads of GATConv / GATv2Conv / TransformerConv (concatenated, channels / heads each)
hetero: false           # true: one layer per edge type over pose / landmark nodes (torch_geometric.nn.to_hetero)
conv_kwargs: {}         # more keyword arguments of the layer class, e.g. +model.conv_kwargs.aggr=max for SAGEConv
mlp_channels: [64, 32]  # hidden sizes after the concatenation (paper: 64, 32); a final layer to 1 logit is added
target_bias: false      # keep the layers' bias terms in the target embedding (the target as an isolated node)
target_blind: false     # true: zero the target embedding (the target-blind control, variant=target_blind)
