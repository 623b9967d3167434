r"""Collecting whole episodes without copying the map at every step.

:meth:`~torchrl.envs.EnvBase.rollout` stores every entry of every step: the map
(``node_class``, ``edge_index``, ...: ``[B, N]`` and ``[B, 2, E]`` tensors, in the root
and under ``"next"``) is copied ``T`` times, passed through ``torch.where`` for rows that
are already done (``break_when_all_done``) and stacked — most of a rollout's memory
traffic, for tensors that never change within an episode.

:func:`rollout_episodes` gives ``env.rollout(max_steps, policy, break_when_all_done=True)``'s
result (entry by entry; tested) from TorchRL's manual loop — :meth:`~torchrl.envs.EnvBase.reset`,
the policy, :meth:`~torchrl.envs.EnvBase.step`, :meth:`~torchrl.envs.EnvBase.step_mdp`,
with ``"_step"`` marking the rows still playing from the second step on, exactly as
``rollout`` does — and keeps the stored data lean:

- episode-static entries (``static_keys``) are kept once, from the first step, and come
  back as ``[B, T, ...]`` views of it (stride 0 along ``T``), read-only;
- every other entry is kept per step and stacked once at the end, where the rows past
  their episode's end get their last step's values: what ``rollout``'s per-step
  ``torch.where`` over the whole TensorDict gives;
- nothing else: ``rollout``'s generic per-step work (a copy and a ``where`` of the stored
  step, the done check over the done spec) and its final stack of TensorDicts are what the
  loop leaves out (``benchmarks/throughput.py`` measures the difference).

The loop has two ways to stop, chosen once per call by
:func:`keys_rl.masks.host_reads_are_cheap`. On the CPU it reads "does any row still
play?" after every step and marks the rows still playing with ``"_step"``. Off the CPU it
never waits for the device, which that read would: every row steps (no ``"_step"``; the
rows past their end get the same fill), the check is read once the device has computed
it (:class:`_HostFlag`, a non-blocking copy), one or more steps late, and the steps
recorded after the last one any row played are dropped: the same rollout, with the steps
a training update takes free of host reads (tested by counting them).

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
from tensordict import TensorDict, TensorDictBase

from keys_rl.envs.semantic_map import EPISODE_STATIC_KEYS
from keys_rl.masks import any_true, host_reads_are_cheap

__all__ = ["EPISODE_STATIC_KEYS", "rollout_episodes"]


class _HostFlag:
    """A 0-d bool tensor's value on the host, known once the device has computed it: never waited for.

    On CUDA a non-blocking copy to pinned memory and an event; elsewhere a plain copy
    (on CPU, which runs these paths in tests, it is the value itself).
    """

    def __init__(self, flag: torch.Tensor):
        if flag.device.type == "cuda":
            self._host = torch.empty((), dtype=flag.dtype, pin_memory=True)
            self._host.copy_(flag, non_blocking=True)
            self._ready = torch.cuda.Event()
            self._ready.record()
        else:
            self._host, self._ready = flag.to("cpu"), None

    def known_false(self) -> bool:
        """True if the device has computed the flag and it is False (False while it is not known yet)."""
        if self._ready is not None and not self._ready.query():
            return False
        return not self._host.numpy().item()  # a host array: no device read


class _Steps:
    """The stored data of a rollout: static entries of the first step, the other entries of every step."""

    def __init__(self, static_keys: Sequence):
        self.keys = tuple(static_keys)
        self.first: dict | None = None
        self.names: list = []  # the static entries present (root and "next"), fixed at the first step
        self.steps: dict = {}  # per-step entry -> its value at every step
        self.played: list = []  # per step: the rows that played it (None: all)

    def record(self, td: TensorDictBase, playing: torch.Tensor | None) -> None:
        """Keeps step ``td`` (after ``env.step``: its root and ``"next"`` entries), which the rows ``playing`` played."""
        if self.first is None:
            keys = list(td.keys(True, True))
            self.names = [n for k in self.keys for n in (k, ("next", k)) if n in keys]
            self.first = {k: td.get(k) for k in self.names}
            self.steps = {n: [] for n in keys if n != "_step" and n not in self.names}  # "_step": the loop's own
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
        self.played.append(playing)

    def rollout(self, batch: int, device, trim: bool = False) -> TensorDictBase:
        """The ``[batch, T]`` rollout of the ``T`` steps recorded (dims named ``[None, "time"]``).

        ``trim``: ``T`` is the last step some row played (the steps after it were recorded
        with no row playing).
        """
        B, T = batch, len(self.played)
        played = [torch.ones(B, dtype=torch.bool, device=device) if p is None else p for p in self.played]
        # the step whose values a row shows at t: t while it plays, then its last step played
        # (rows stop for good: the playing rows only ever shrink)
        last = torch.stack(played, 1).sum(1, keepdim=True) - 1  # [B, 1]
        if trim:
            T = int(last.max()) + 1
        out = TensorDict(batch_size=[B, T], device=device)
        for key, value in (self.first or {}).items():
            out.set(key, value.unsqueeze(1).expand(B, T, *value.shape[1:]))
        if self.steps:
            t = torch.arange(T, device=device)
            fill = bool((t > last).any())  # some (row, t) after its row's end: it takes the row's last step
            # the flat [B * T] entry each (row, t) shows, gathered in one pass (faster than writing the filled rows
            # over the stacked ones: most rows of a training wave end early)
            shown = (torch.minimum(t, last) + torch.arange(B, device=device)[:, None] * T).reshape(-1)
            for key, values in self.steps.items():
                stacked = torch.stack(values[:T], 1)
                if fill:
                    stacked = stacked.flatten(0, 1).index_select(0, shown).view(stacked.shape)
                out.set(key, stacked)
        return out.refine_names(..., "time")


def _still_playing(td: TensorDictBase, done_keys: Sequence, playing: torch.Tensor | None) -> torch.Tensor:
    """``[B]`` bool: the rows ``playing`` (None: all) that ended in no done entry (done, terminated, ...) of ``td``."""
    ended = None
    for key in done_keys:
        value = td.get(key)
        ended = value if ended is None else ended | value
    still = ~ended.reshape(td.shape[0])
    return still if playing is None else playing & still


def rollout_episodes(env, max_steps: int, policy=None, *, static_keys: Sequence = EPISODE_STATIC_KEYS
                     ) -> TensorDictBase:
    """``env.rollout(max_steps, policy, break_when_all_done=True, auto_reset=True)``, stored without per-step map copies.

    Every row plays one episode from a fresh reset (as in :func:`keys_rl.train.train`);
    the rollout stops when every row is done or after ``max_steps`` steps. Entries named
    in ``static_keys`` (root and ``"next"``) must not change during an episode (checked)
    and come back as broadcast views of the first step.

    Args:
        env: a TorchRL env with batch size ``[B]`` and done entries of shape ``[B, 1]``
            (its ``_post_step_mdp_hooks``, if any, run at every step, as in ``rollout``).
        max_steps: the longest episode (the env's budget).
        policy: the acting module (``None``: ``env.rand_action``).
        static_keys: entries that stay fixed within an episode.

    Returns:
        the ``[B, T]`` rollout (dims named ``[None, "time"]``), equal to ``env.rollout``'s.
    """
    policy = env.rand_action if policy is None else policy
    hook = getattr(env, "_post_step_mdp_hooks", None)
    kept = _Steps(static_keys)
    B = env.batch_size[0]
    td, playing = env.reset(), None
    read_now = host_reads_are_cheap(td.get(env.done_keys[0]))  # the one place that picks the way to stop
    lagged = None  # off the CPU: whether any row plays the step just taken, read once the device has computed it
    for t in range(max_steps):
        out = policy(td)
        if out is not td:
            td.update(out)
        td = env.step(td)
        next_td = env.step_mdp(td)
        if hook is not None:
            td, next_td = hook(td, next_td)
        kept.record(td, playing)
        if t == max_steps - 1:
            break
        td = next_td
        playing = _still_playing(td, env.done_keys, playing)
        if read_now:
            if not bool(playing.any()):
                break
            td.set("_step", playing)  # the rows still playing (env.step pops it again)
        else:
            # every row steps (the rows past their end get the recorder's fill, as with "_step"), the check is read
            # once it is computed, and the steps recorded past the last one played are dropped
            if lagged is not None and lagged.known_false():
                break
            lagged = _HostFlag(any_true(playing))
    return kept.rollout(B, env.device, trim=lagged is not None)
