# PPO: TorchRL's stock ClipPPOLoss + GAE; the settings it shares with A2C are in _actor_critic.yaml.
#   python -m keys_rl.train algo=ppo
defaults:
  - _actor_critic
  - _self_
name: ppo
frames_per_batch: 1280  # train.batch_size rows x 20 steps
epochs: 4               # passes over each collected batch (GAE recomputed before each)
minibatch_size: 320     # frames per gradient step
lr: 1.0e-3
clip_epsilon: 0.2
normalize_advantage: true
