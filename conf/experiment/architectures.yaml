# @package _global_
# The architecture study the paper did not run: its 1-layer GCN against deeper GCNs and other PyG layers
# (conf/architecture/*.yaml), 3 seeds each, trained on env 0 (the paper's fixed-layout protocol, 50,000
# episodes) and evaluated on the training environment and the held-out sets with the same episodes for all.
#
#   python -m keys_rl.train -m +experiment=architectures hydra/launcher=joblib hydra.launcher.n_jobs=2
#   python -m keys_rl.train -m +experiment=architectures architecture=gcn1,gat seed=0   # a part of it
#   python -m keys_rl.report outputs/sweeps/architectures          # a column per architecture
#
# Re-running the same command continues the sweep (skip_existing, resume), as for +experiment=paper.
defaults:
  - /variant: scratch
  - /layouts: fixed
  - /architecture: gcn1
  - _self_

compute:
  threads: 1                # one torch thread per job: jobs run in parallel (joblib: one per core)
skip_existing: true
resume: true

env:
  id: 0
train:
  episodes: 50000
  progress: false
log:
  every: 1000

eval:
  episodes: 1000
  env_sets: [train, unseen_env, unseen_classes]
  baselines: [random, oracle]
  seed: 100000

hydra:
  sweep:
    dir: outputs/sweeps/architectures
    subdir: ${architecture}/env${env.id}_seed${seed}
  sweeper:
    params:
      architecture: gcn1,gcn2,gcn3,sage,gat,gin,hetero_sage
      seed: range(0,3)
