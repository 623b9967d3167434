# Fast proxy pre-training: the task of proxy/paper.yaml (same maps, labels, loss and held-out
# batches) with 8 query classes per map, so one GCN pass serves 8 rows; fewer, larger steps.
defaults:
  - paper
  - _self_
steps: 500
batch_size: 2          # maps per minibatch (x queries_per_map rows)
queries_per_map: 8
lr: 2.0e-2
