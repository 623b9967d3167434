# python -m keys_rl.pretrain: the proxy task of the paper (which poses see an instance of class c?)
# on random maps without ontology rules or hidden model. Writes a checkpoint of the policy network.
#   python -m keys_rl.pretrain                      # -> outputs/pretrained/<vectors>_<ontology>_<arch>.../policy.pt
#   python -m keys_rl.pretrain output=/tmp/p.pt proxy.steps=500
defaults:
  - env: paper           # only env.world (map sizes) and env.ontology (class list) are used
  - vocab: bundled
  - model: gcn
  - proxy: paper         # proxy=fast_transfer: ~16x faster, fine-tunes alike (docs/pretraining.md)
  - _self_

seed: 0
device: cpu
threads: null            # torch.set_num_threads; null: 1 thread for small updates, else all cores (keys_rl/runtime.py)
malloc_reuse: true       # Linux/glibc: keep freed tensor memory for reuse (keys_rl/runtime.py); false: glibc's defaults
deterministic_algorithms: true  # torch.use_deterministic_algorithms: same seed, same numbers with any thread count
output: null             # null: the default location that `+experiment=pretrained` uses
pretrain_seed: ${seed}   # part of the default location's name

hydra:
  run:
    dir: outputs/pretrain/${now:%Y-%m-%d}/${now:%H-%M-%S}
  job:
    chdir: false
