# A2C: TorchRL's stock A2CLoss + GAE; the settings it shares with PPO are in _actor_critic.yaml.
#   python -m keys_rl.train algo=a2c
defaults:
  - _actor_critic
  - _self_
name: a2c
frames_per_batch: 320   # train.batch_size rows x 5 steps
epochs: 1               # one gradient step per collected batch (A2C is on-policy without clipping)
minibatch_size: 320     # the whole batch
lr: 3.0e-3
