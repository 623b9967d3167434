# What algo=ppo and algo=a2c share (pulled in by both through `defaults`; not an algorithm of its own):
# TorchRL's stock loss + GAE, trained on a torchrl Collector over SemanticMapEnv (keys_rl/algos),
# with the same actor, evaluation and checkpoint as REINFORCE, and a critic on the GCN embedding (keys_rl/nn/critic.py).
# The env runs train.batch_size rows; the run stops after train.episodes finished episodes or max_seconds.
# train.lr / lr_schedule are REINFORCE's and not read here (train.snapshot_every and train.gamma are).
name: ???               # set by each algorithm's file
frames_per_batch: ???   # frames per collection (train.batch_size rows x steps; episodes run on across batches)
epochs: ???             # passes over each collected batch
minibatch_size: ???     # frames per gradient step
lr: ???                 # Adam, constant
max_grad_norm: 1.0      # clip the gradient norm of each step (null: no clipping)
gamma: ${train.gamma}   # the discount: every algorithm's (conf/config.yaml), so all optimise one objective
lmbda: 0.95             # GAE's lambda
entropy_coeff: 0.01
critic_coeff: 1.0
loss_critic_type: smooth_l1
max_seconds: null       # wall-clock budget of the training loop (null: none; train.episodes still applies)
critic:
  share_trunk: false    # false: the critic's own copy of the GCN layers; true: the actor's (trained by both losses)
  hidden: 64            # width of the critic's value MLP (keys_rl/nn/critic.py)
