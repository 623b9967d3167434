# REINFORCE, the paper's algorithm (the default): keys_rl.train's loop of full-episode waves with
# keys_rl.objectives.ReinforceLoss; its settings are the `train` and `loss` entries of conf/config.yaml.
name: reinforce
