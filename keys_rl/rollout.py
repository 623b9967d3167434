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

The other per-step entries are taken out of TorchRL's stacking too: once some rows are
done, :meth:`~torchrl.envs.EnvBase.rollout` passes every stored step through
``torch.where`` (a TensorDict op over every entry) to repeat the done rows' last values,
and on CPU ``where`` over a ``[64, 1500]`` mask alone costs about 0.5 ms (bitwise ops on
the same mask: 0.03 ms). The hook keeps each step's entries and the rows that played it
(``"_step"``); afterwards each entry is stacked once and the rows past their end get
their last step's values, which is what the ``where`` chain gives.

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

from keys_rl.envs import EPISODE_STATIC_KEYS

__all__ = ["EPISODE_STATIC_KEYS", "rollout_episodes"]


class _Trim:
    """The hook: keeps static entries of the first step and the other entries of every step out of the stacking."""

    def __init__(self, static_keys: Sequence, previous):
        self.keys, self.previous = tuple(static_keys), previous
        self.first: dict | None = None
        self.names: list = []  # the static entries present (root and "next"), fixed at the first step
        self.steps: dict = {}  # per-step entry -> its value at every step
        self.played: list = []  # per step: the rows that played it ("_step"; None: all)

    def __call__(self, td: TensorDictBase, td_next: TensorDictBase):
        if self.previous is not None:
            td, td_next = self.previous(td, td_next)
        if self.first is None:
            keys = list(td.keys(True, True))
            self.names = [n for k in self.keys for n in (k, ("next", k)) if n in keys]
            self.first = {k: td.get(k) for k in self.names}
            # every other entry is stacked here ("_step" is TorchRL's own and is popped from the copy)
            self.steps = {n: [] for n in keys if n != "_step" and n not in self.names}
        seen = 0
        for k, v in td.items(True, True):  # one pass over the step's entries
            values = self.steps.get(k)
            if values is not None:
                values.append(v)
            elif k in self.first:  # guard: a static entry that changed would be silently wrong
                ref = self.first[k]
                if v is not ref and not torch.equal(v, ref):
                    raise RuntimeError(f"rollout_episodes: entry {k!r} changed within an episode; "
                                       "it cannot be treated as episode-static (pass static_keys=()).")
            elif k != "_step":
                raise RuntimeError(f"rollout_episodes: entry {k!r} is not in the first step; the env must write "
                                   "the same entries at every step.")
            else:
                continue
            seen += 1
        if seen != len(self.steps) + len(self.names):
            missing = [k for k in (*self.names, *self.steps) if td.get(k, None) is None]
            raise RuntimeError(f"rollout_episodes: entries {missing} of the first step are missing at step "
                               f"{len(self.played)}; the env must write the same entries at every step.")
        self.played.append(td.get("_step", None))
        # nothing is left for TorchRL to copy, mask (torch.where over every entry) and stack: restore() puts it back
        return td.empty(), td_next

    def restore(self, out: TensorDictBase) -> None:
        """Puts the trimmed entries back into the stacked ``[B, T]`` rollout ``out``."""
        B, T = out.shape[0], out.shape[1]
        for key, value in (self.first or {}).items():
            out.set(key, value.unsqueeze(1).expand(B, T, *value.shape[1:]))
        if not self.steps:
            return
        played = [torch.ones(B, dtype=torch.bool, device=out.device) if p is None else p.reshape(B)
                  for p in self.played[:T]]
        # the step whose values a row shows at t: t while it plays, then its last step played
        # (rows stop for good: TorchRL's partial steps only ever shrink)
        last = torch.stack(played, 1).sum(1, keepdim=True) - 1  # [B, 1]
        rows, steps = (torch.arange(T, device=out.device) > last).nonzero(as_tuple=True)  # (row, t) after its end
        for key, values in self.steps.items():
            stacked = torch.stack(values[:T], 1)
            if rows.numel():  # copy whole rows (a gather over [B, T, N] booleans is ~10x slower on CPU)
                stacked[rows, steps] = stacked[rows, last[rows, 0]]
            out.set(key, stacked)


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
    hook.restore(out)
    return out
