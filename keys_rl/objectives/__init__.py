"""keys_rl.objectives."""

from keys_rl.objectives.reinforce import BASELINES, ReinforceLoss, episode_stats, reward_to_go, valid_steps

__all__ = ['BASELINES', 'ReinforceLoss', 'episode_stats', 'reward_to_go', 'valid_steps']
