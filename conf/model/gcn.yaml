# The paper's policy network (keys_rl.nn.GCNPolicyNet): one Kipf GCN layer d -> 64,
# target embedding relu(y_target Theta) with the same Theta, concatenation, MLP 128 -> 64 -> 32 -> 1.
name: gcn
gcn_channels: [64]      # output size of each GCN layer (paper: one layer of 64)
mlp_channels: [64, 32]  # hidden sizes after the concatenation (paper: 64, 32); a final layer to 1 logit is added
target_bias: false      # add the GCN bias to the target embedding (paper formula: no bias)
target_blind: false     # true: zero the target embedding (the target-blind control, variant=target_blind)
history: false          # true: also read the env's history features (env.history=true): the network runs every step
similarity: false       # bilinear: also feed the MLP the target-landmark word-vector similarity (keys_rl/nn/similarity.py)
similarity_rank: 8      # rank of the learned bilinear similarity (model.similarity=bilinear)
