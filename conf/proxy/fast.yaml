# Fast proxy pre-training (opt-in: proxy=fast): the task of proxy/paper.yaml (same maps, labels, loss
# and held-out batches) on one fresh map per step with 32 query classes, so one GCN pass serves 32
# rows, the poses that see no landmark scored once (weighted), and 500 steps at a higher learning rate.
# Same held-out AUC / R-precision as proxy=paper, much faster, BUT its checkpoints are sharper and
# fine-tune worse and less reliably (+experiment=pretrained): not the default (docs/pretraining.md).
defaults:
  - paper
  - _self_
steps: 500
batch_size: 1            # maps per minibatch (x queries_per_map rows)
queries_per_map: 32      # of the 37 proxy classes, drawn among those present in the map
merge_blank_poses: true
lr: 2.0e-2
