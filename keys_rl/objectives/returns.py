r"""Returns of a batch of episodes stored as a ``[B, T]`` rollout.

Row ``b`` of a rollout holds one episode from its first step (as
:meth:`~torchrl.envs.EnvBase.rollout` of full episodes returns them, and
:func:`keys_rl.envs.rollout.rollout_episodes`); the steps after the row's first ``done`` are
padding (they repeat the last step) and carry no weight.

Example:
    >>> import torch
    >>> done = torch.tensor([[False, True, True], [False, False, True]])
    >>> reward = torch.tensor([[0.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    >>> valid = valid_steps(done)
    >>> valid.tolist()
    [[True, True, False], [True, True, True]]
    >>> reward_to_go(reward, valid, 0.5).tolist()
    [[0.5, 1.0, 0.0], [0.0, 0.0, 0.0]]
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from keys_rl import keys as K

__all__ = ["episode_stats", "reward_to_go", "valid_steps"]


def valid_steps(done: torch.Tensor) -> torch.Tensor:
    """``[B, T]`` bool: the steps up to and including each row's first ``done``.

    Args:
        done: the done flags of the transitions (``("next", "done")``).

    Shapes:
        - **done:** ``[B, T]`` or ``[B, T, 1]``
        - **output:** ``[B, T]``
    """
    done = done.reshape(done.shape[0], done.shape[1]).to(torch.long)
    return (done.cumsum(1) - done) == 0


def reward_to_go(reward: torch.Tensor, valid: torch.Tensor, gamma: float) -> torch.Tensor:
    r""":math:`G_t = \sum_{k \ge t} \gamma^{k-t} r_k` over the valid steps of each row (0 elsewhere).

    On the valid steps this is TorchRL's
    :func:`~torchrl.objectives.value.functional.reward2go` ``(reward, done, gamma)`` of
    complete episodes (tested). The conventions differ: ``reward2go`` takes ``done`` of
    ``reward``'s shape with time at ``time_dim`` (``-2``: ``[B, T, 1]``) and starts a new
    trajectory after every ``done``; here time is dim 1, the output is ``[B, T]``, the
    padding after the first ``done`` (``valid``: :func:`valid_steps`) is 0 and its rewards
    never enter a return, and :math:`\gamma^k` is never truncated.

    Args:
        reward: the rewards of the transitions (``("next", "reward")``).
        valid: the steps of each row's episode.
        gamma: the discount (1.0: undiscounted).

    Shapes:
        - **reward:** ``[B, T]`` (or ``[B, T, 1]``); **valid:** ``[B, T]``
        - **output:** ``[B, T]``
    """
    reward = torch.where(valid, reward.reshape(valid.shape), 0.0)
    out = torch.zeros_like(reward)
    acc = torch.zeros_like(reward[:, 0])
    for t in range(reward.shape[1] - 1, -1, -1):
        acc = reward[:, t] + gamma * acc
        out[:, t] = acc
    return torch.where(valid, out, 0.0)


def episode_stats(rollout: TensorDictBase, reward_key: NestedKey = K.REWARD, done_key: NestedKey = K.DONE) -> dict:
    """Per-episode ``success`` (any positive reward), ``steps`` and ``return`` (undiscounted) of a rollout.

    Args:
        rollout: a ``[B, T]`` rollout with ``("next", reward_key)`` and ``("next", done_key)``.

    Shapes:
        - **output:** a dict of three ``[B]`` tensors

    Example:
        >>> from tensordict import TensorDict
        >>> ro = TensorDict({"next": {"done": torch.tensor([[[False], [True]]]),
        ...                           "reward": torch.tensor([[[0.0], [1.0]]])}}, batch_size=[1, 2])
        >>> {k: v.tolist() for k, v in episode_stats(ro).items()}
        {'success': [True], 'steps': [2], 'return': [1.0]}
    """
    done = rollout.get(("next", done_key))
    valid = valid_steps(done)
    reward = torch.where(valid, rollout.get(("next", reward_key)).reshape(valid.shape), 0.0)
    return {"success": (reward > 0).any(1), "steps": valid.sum(1), "return": reward.sum(1)}
