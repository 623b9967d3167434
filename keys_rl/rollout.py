r"""Collecting whole episodes without copying the map at every step.

:meth:`~torchrl.envs.EnvBase.rollout` stores every entry of every step: the map
(``node_class``, ``edge_index``, ...: ``[B, N]`` and ``[B, 2, E]`` tensors, in the root
and under ``"next"``) is copied ``T`` times, passed through ``torch.where`` for rows that
are already done (``break_when_all_done``) and stacked — most of a rollout's memory
traffic, for tensors that never change within an episode.

:func:`rollout_episodes` runs the very same loop (it *is* ``env.rollout``: same policy
calls, same env steps, same random numbers) but drops those episode-static entries from
what is stacked, through the env's ``_post_step_mdp_hooks`` (the TorchRL hook meant to
trim the data a rollout stacks), and puts them back afterwards as ``[B, T, ...]`` views
of the first step (stride 0 along ``T``). The result equals ``env.rollout(...)`` entry
by entry; only the static entries are read-only broadcast views instead of copies.

Example:
    >>> import torch
    >>> from keys_rl import SemanticMapEnv
    >>> env = SemanticMapEnv(batch_size=4, seed=0)
    >>> td = rollout_episodes(env, env.budget)
    >>> td["node_class"].shape[:2] == td["action"].shape[:2], td["node_class"].stride(1)
    (True, 0)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from keys_rl import keys as K

__all__ = ["EPISODE_STATIC_KEYS", "rollout_episodes"]

#: observation entries :class:`~keys_rl.envs.SemanticMapEnv` never changes within an episode
EPISODE_STATIC_KEYS = (K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ROOM,
                       K.EDGE_LENGTH)


class _Trim:
    """The hook: remembers the static entries of the first step, removes them from every stacked step."""

    def __init__(self, keys: Sequence, previous):
        self.keys, self.previous, self.first = tuple(keys), previous, None

    def __call__(self, td: TensorDictBase, td_next: TensorDictBase):
        if self.previous is not None:
            td, td_next = self.previous(td, td_next)
        present = [k for k in self.keys if k in td.keys()]
        names = [*present, *(("next", k) for k in present if ("next", k) in td.keys(True))]
        if self.first is None:
            self.first = {k: td.get(k) for k in names}
        else:
            for k in names:  # guard: a static entry that changed would be silently wrong
                v, ref = td.get(k), self.first.get(k)
                if ref is None or (v is not ref and not torch.equal(v, ref)):
                    raise RuntimeError(f"rollout_episodes: entry {k!r} changed within an episode; "
                                       "it cannot be treated as episode-static (pass static_keys=()).")
        return td.exclude(*names), td_next


def rollout_episodes(env, max_steps: int, policy=None, *, static_keys: Sequence = EPISODE_STATIC_KEYS,
                     **rollout_kwargs) -> TensorDictBase:
    """``env.rollout(max_steps, policy, break_when_all_done=True, auto_reset=True)`` without per-step map copies.

    Every row plays one episode from a fresh reset (as in :func:`keys_rl.train.train`);
    entries named in ``static_keys`` (root and ``"next"``) must not change during it
    (checked) and come back as broadcast views of the first step.

    Args:
        env: a batched env (its ``_post_step_mdp_hooks`` is borrowed for the call).
        max_steps: the longest episode (the env's budget).
        policy: the acting module (``None``: random actions).
        static_keys: entries that stay fixed within an episode.
        **rollout_kwargs: further arguments of :meth:`~torchrl.envs.EnvBase.rollout`.

    Returns:
        the ``[B, T]`` rollout, equal to ``env.rollout``'s.
    """
    rollout_kwargs.setdefault("break_when_all_done", True)
    rollout_kwargs.setdefault("auto_reset", True)
    had = "_post_step_mdp_hooks" in vars(env)
    hook = _Trim(static_keys, env._post_step_mdp_hooks)
    env._post_step_mdp_hooks = hook
    try:
        out = env.rollout(max_steps, policy, **rollout_kwargs)
    finally:
        if had:
            env._post_step_mdp_hooks = hook.previous
        else:
            del env._post_step_mdp_hooks
    B, T = out.shape[0], out.shape[1]
    for key, value in (hook.first or {}).items():
        out.set(key, value.unsqueeze(1).expand(B, T, *value.shape[1:]))
    return out
