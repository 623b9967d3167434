# python -m keys_rl.evaluate policy=<random|oracle|oracle_paper|oracle_static|oracle_prior|oracle_blind|CHECKPOINT> eval.env_set=<train|unseen_env|unseen_classes>
defaults:
  - env: paper
  - vocab: bundled
  - compute: fastest        # reference | fast | fastest, and threads, device (conf/compute)
  - _self_

policy: random          # a baseline name (keys_rl.baselines.BASELINES: random, oracle, oracle_prior, ...) or a checkpoint file
seed: 0                 # env generator seed (and the baselines' own generator): same seed, same episodes

eval:
  episodes: 1000
  env_set: train        # train | unseen_env | unseen_classes
  batch_size: 1000      # parallel episodes per wave (capped at eval.episodes)
  fresh_layouts: null   # null: use env.fresh_layouts; true: a new layout every episode
  deterministic: false  # true: act with the policy's mode instead of sampling goals
  path: true            # random start pose; also report path length and SPL (cheap; keys_rl.evaluate docstring)
  map: null             # a keys_rl.map file to play on instead of the generated layouts (examples/apartment.json)
  allow_extra_classes: true  # keep the map's landmark classes outside the ontology (never spawn sites); false: refuse
  vectors: null         # the vector file a checkpoint was trained with, if it moved (only classes new to it read it)
  progress: true

hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/evaluate-multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: evaluate         # the module is keys_rl/evaluate/__main__.py; Hydra would name the job after its file
    chdir: false
