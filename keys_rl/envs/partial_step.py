"""Partial steps: a step of only the rows still playing, equal to the full step on those rows.

TorchRL marks the rows a batched rollout still plays with ``"_step"`` (the others' episodes
are over). A full step computes every row regardless; late in an evaluation wave of a
large batch only a few rows still play, and :func:`partial_step` computes only those.

It is equal to the full step on every row, in what a rollout reads: each played row gets
exactly the observation, reward and next state the full step gives it; the other rows keep
their state and show their last observation, with zero reward (their episodes are over,
and TorchRL does not read them).

The choice is made in one place, :func:`takes_partial_step` (called by
:meth:`SemanticMapEnv._step <keys_rl.envs.SemanticMapEnv._step>`): only in batches of at
least :data:`MIN_ROWS` rows with at most a share :data:`MAX_SHARE` of them playing (below a
few hundred rows the bookkeeping costs more than stepping every row: training batches step
fully), and only where counting the rows costs no wait for a device (on CPU: see
:func:`keys_rl.masks.host_reads_are_cheap`).

Example:
    >>> steps_partially(1000, 100), steps_partially(1000, 600), steps_partially(64, 1)
    (True, False, False)
"""

from __future__ import annotations

from collections.abc import Callable, Collection
from functools import partial

import torch
from tensordict import TensorDictBase
from torch import Tensor

from keys_rl import keys as K
from keys_rl.masks import host_reads_are_cheap, repeats_one_row

__all__ = ["MAX_SHARE", "MIN_ROWS", "partial_step", "rows_of", "steps_partially", "takes_partial_step"]

#: partial steps only in batches of at least this many rows ...
MIN_ROWS = 256
#: ... with at most this share of them playing
MAX_SHARE = 0.5


def steps_partially(batch: int, playing: int) -> bool:
    """Whether a step of a ``batch``-row env with ``playing`` rows in ``"_step"`` computes only those rows (on CPU)."""
    return batch >= MIN_ROWS and playing <= MAX_SHARE * batch


def takes_partial_step(played: Tensor) -> bool:
    """Whether a step with the ``[B]`` bool rows ``played`` is a :func:`partial_step` (a host read, on CPU only)."""
    return host_reads_are_cheap(played) and steps_partially(played.numel(), int(played.sum()))


def rows_of(value: Tensor, index: Tensor) -> Tensor:
    """``value[index]`` (rows of the first dim); a broadcast view where ``value`` repeats one row (stride 0).

    A fixed layout is held as broadcast views of its one map (:class:`~keys_rl.envs.SemanticMapEnv`,
    :class:`~keys_rl.envs.AgentStackEnv`): all its rows are that map, so any rows of it are too, and
    indexing would copy the map once per row (``edge_index`` of 640 rows: 30 MB) for the same values.

    Example:
        >>> row = torch.arange(3)[None].expand(4, 3)
        >>> part = rows_of(row, torch.tensor([0, 2]))
        >>> part.tolist(), part.stride()
        ([[0, 1, 2], [0, 1, 2]], (0, 1))
    """
    if repeats_one_row(value):
        return value[:1].expand(index.numel(), *value.shape[1:])
    return value[index]


def partial_step(step: Callable[[TensorDictBase, TensorDictBase], TensorDictBase], state: TensorDictBase,
                 tensordict: TensorDictBase, played: Tensor, action_keys: Collection, static: Collection
                 ) -> tuple[TensorDictBase, TensorDictBase]:
    """``step`` on the rows ``played`` marks only: ``(observation, next state)`` of every row.

    Args:
        step: ``step(state, actions) -> observation`` of the env's full step on any rows;
            it may update the ``state`` container it gets (never its tensors).
        state: ``[B]`` the env's state (each entry per row).
        tensordict: ``[B]`` the step's input: the actions, and the last observation.
        played: ``[B]`` bool, the rows that play.
        action_keys: the entries of ``tensordict`` that ``step`` reads.
        static: entries of the state and observation that no step changes (the map, the
            target): kept as the state's own, unindexed tensors.

    Returns:
        The observation (the played rows': ``step``'s; the others': their last one, reward
        0) and the next state (the played rows': after ``step``; the others' as they were).
    """
    idx = played.nonzero().squeeze(-1)
    stepped = state.apply(partial(rows_of, index=idx), batch_size=[idx.numel()])
    sub = step(stepped, tensordict.select(*action_keys)[idx])
    new = state.clone(False)
    for key in stepped.keys():  # entries a step changes: the static ones are left as they are
        if key not in static:
            new.set(key, state.get(key).index_put((idx,), stepped.get(key)))
    out = tensordict.select(*sub.keys(True, True), strict=False).exclude(K.REWARD).clone(False)
    for key in sub.keys(True, True):
        if key in static:  # the map and the target: the state's own (unindexed) entries
            out.set(key, new.get(key))
            continue
        value = sub.get(key)
        base = out.get(key, None)
        if base is None:  # first seen this step (reward): zeros for the rows that do not play
            base = torch.zeros((played.numel(), *value.shape[1:]), dtype=value.dtype, device=value.device)
        out.set(key, base.index_put((idx,), value))
    return out, new
