# Proxy pre-training task, the paper's protocol (paper: "A Proxy Task for Pre-Training the Policy Network"):
# 3,000 minibatches of 16 fresh maps, one query class per minibatch. proxy=fast_transfer is the same task
# with several query classes per map (docs/pretraining.md).
steps: 3000            # minibatches; chosen with experiment/pretrained's entropy bonus (README), alone within noise of 1500
batch_size: 16         # proxy maps per minibatch, drawn fresh every step
queries_per_map: null  # null: one query class per minibatch (the paper); k: k distinct classes per map (rows = maps x k)
merge_blank_poses: false  # score the poses of a row that see no landmark once, weighted (same loss; one-layer GCN only)
lr: 3.0e-3             # Adam
weight_decay: 0.0      # 0: Adam (the paper); > 0: AdamW with this decoupled weight decay
ema: null              # null: the last weights (the paper); a decay (e.g. 0.99): save an exponential average of the weights
classes: [furniture, targets]   # classes placed in proxy maps; unseen targets never are
eval_batches: 8        # held-out proxy minibatches for AUC / precision / recall ...
eval_maps: 16          # ... of this many maps and one query class each, whatever the recipe (same held-out poses)
progress: true
