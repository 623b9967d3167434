# Fast proxy pre-training whose checkpoints fine-tune like proxy=paper's (opt-in: proxy=fast_transfer): the task of
# proxy/paper.yaml (same maps, labels, loss and held-out batches) on one fresh map per step with 32 query classes, so
# one GCN pass serves 32 rows, the poses that see no landmark scored once (weighted), and 500 steps at a higher
# learning rate; with AdamW's decoupled weight decay, which keeps the weights small, and an exponential moving
# average of the weights saved instead of the last ones. ~16x faster than proxy=paper, the same held-out AUC /
# R-precision, and the same episodes to 0.9 when fine-tuned (+experiment=pretrained) over 10 checkpoints
# (docs/pretraining.md). Without the last two (proxy.weight_decay=0 proxy.ema=null: the former proxy=fast, removed
# in issue #31) the checkpoints are sharper and fine-tune worse and less reliably.
defaults:
  - paper
  - _self_
steps: 500
batch_size: 1            # maps per minibatch (x queries_per_map rows)
queries_per_map: 32      # of the 37 proxy classes, drawn among those present in the map
merge_blank_poses: true
lr: 2.0e-2
weight_decay: 0.1
ema: 0.99
