# python -m keys_rl.train: the paper's GCN policy trained with REINFORCE on one environment,
# then evaluated on the `train` and `unseen_env` sets. Examples:
#   python -m keys_rl.train                              # env 0, seed 0, 50,000 episodes
#   python -m keys_rl.train env.id=7 seed=3 train.episodes=20000
#   python -m keys_rl.train +experiment=paper_faithful   # lr 1e-4, one episode per update, no baseline
#   python -m keys_rl.train log.logger=tensorboard       # needs pip install 'keys_rl[tensorboard]'
defaults:
  - env: paper
  - vocab: bundled
  - model: gcn
  - algo: reinforce         # reinforce (the paper's) | ppo | a2c (conf/algo, keys_rl/algos)
  - compute: fastest        # reference | fast | fastest, and threads, device (conf/compute, keys_rl/compute)
  - _self_

seed: 0                 # weights init, action sampling (torch.manual_seed) and the training env's generator
run_dir: null           # null: Hydra's run directory (outputs/train/<date>/<time>)
pretrained: null        # path of a policy checkpoint to initialise the network from (must match model/vocab/ontology)
resume: false           # continue from <run_dir>/resume.pt (written every train.snapshot_every episodes)
skip_existing: true     # a run dir that already holds the final metrics.json of this config is not trained again
agents: 1               # independent agents trained together in this process (one stacked model, keys_rl/envs/stack.py);
                        # agent k trains in <run_dir>/agent<k>_env<id>_seed<seed>, exactly as a single run of it would
agent_seeds: null       # agents > 1: one seed per agent (null: seed, seed+1, ..., seed+agents-1)
agent_env_ids: null     # agents > 1: one env id per agent (null: env.id for every agent)

train:
  episodes: 50000       # the paper's budget per agent, rounded up to whole batches
  gamma: 0.5            # discount of the return, every algorithm's; < 1 rewards finding the target in fewer goals
                        # (0.9: ~0.2 more steps)
  batch_size: 64        # episodes per update (parallel rows of the training env, one wave of full episodes)
  lr: 3.0e-3            # Adam (the paper: 1e-4 with one episode per update, see experiment/paper_faithful)
  lr_schedule: cosine   # constant | cosine (anneals from train.lr to train.lr_min over the run)
  lr_min: 1.0e-4
  max_grad_norm: null   # clip the gradient norm (null: no clipping)
  progress: true        # tqdm bar: episodes, success rate, steps
  snapshot_every: 5000  # episodes between resume snapshots (model, optimiser, RNG states, counters); 0: none

log:
  logger: csv           # csv | tensorboard | none  (TorchRL logger, under <run_dir>/curves)
  every: 1000           # episodes per curve point (averages over that window)
  plot: true            # write <run_dir>/training_curves.png

eval:
  episodes: 1000        # per evaluation set (the paper: 1000)
  env_sets: [train, unseen_env]
  seed: 100000          # env seed of the evaluation episodes: the same for every run, apart from training seeds
  batch_size: 1000
  baselines: [oracle, oracle_prior]   # also evaluated on the same episodes; metrics.json gets the steps ratio to each
  baseline_cache: null  # a folder: baseline results stored once per (env, eval set, episodes, seed, batch, code), read
                        # by later jobs (keys_rl/store/result_cache.py; experiment/paper sets one); null: evaluated every run
  progress: false

checkpoint: policy.pt   # file name in the run directory

hydra:
  run:
    dir: outputs/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: outputs/train-multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    name: train         # the module is keys_rl/train/__main__.py; Hydra would name the job after its file
    chdir: false
