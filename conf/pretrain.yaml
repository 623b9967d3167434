# python -m keys_rl.pretrain: the proxy task of the paper (which poses see an instance of class c?)
# on random maps without ontology rules or hidden model. Writes a checkpoint of the policy network.
#   python -m keys_rl.pretrain                      # -> outputs/pretrained/<vectors>_<ontology>_<arch>.../policy.pt
#   python -m keys_rl.pretrain output=/tmp/p.pt proxy.steps=500
defaults:
  - env: paper           # only env.world (map sizes) and env.ontology (class list) are used
  - vocab: bundled
  - model: gcn
  - compute: fastest      # reference | fast | fastest, and threads, device (conf/compute)
  - proxy: paper         # proxy=fast_transfer: ~16x faster, fine-tunes alike (docs/pretraining.md)
  - _self_

seed: 0
output: null             # null: the default location that `+experiment=pretrained` uses
pretrain_seed: ${seed}   # part of the default location's name

hydra:
  run:
    dir: outputs/pretrain/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job:
    chdir: false
