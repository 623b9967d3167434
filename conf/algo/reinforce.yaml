# REINFORCE with reward-to-go, the paper's algorithm (the default): keys_rl.train's loop of full-episode waves
# with keys_rl.objectives.ReinforceLoss. Its other settings are the `train` entries of conf/config.yaml (the
# discount train.gamma is every algorithm's).
name: reinforce
baseline: batch_mean    # none | batch_mean (leave-one-out, per step)
entropy_coeff: 0.0      # weight of the entropy bonus (0: off)
