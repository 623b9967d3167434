# REINFORCE with reward-to-go (keys_rl.objectives.ReinforceLoss).
name: reinforce
gamma: 0.5              # discount of the reward-to-go; < 1 rewards finding the target in fewer goals (0.9: ~0.2 more steps)
baseline: batch_mean    # none | batch_mean (leave-one-out, per step)
entropy_coeff: 0.0      # weight of the entropy bonus (0: off)
