"""keys_rl.objectives: the training losses (TorchRL ``LossModule`` subclasses) and their pieces.

- :mod:`~keys_rl.objectives.returns`: valid steps, reward-to-go and episode statistics of a rollout;
- :mod:`~keys_rl.objectives.reinforce`: :class:`ReinforceLoss`, the paper's REINFORCE;
- :mod:`~keys_rl.objectives.log_prob`: the log-probabilities it needs, the reference and the shortcuts;
- :mod:`~keys_rl.objectives.proxy`: :class:`ProxyLoss`, the proxy pre-training task.
"""

from keys_rl.objectives.proxy import ProxyLoss
from keys_rl.objectives.reinforce import ADVANTAGE_BASELINES, ReinforceLoss
from keys_rl.objectives.returns import episode_stats, reward_to_go, valid_steps

__all__ = ["ADVANTAGE_BASELINES", "ProxyLoss", "ReinforceLoss", "episode_stats", "reward_to_go", "valid_steps"]
