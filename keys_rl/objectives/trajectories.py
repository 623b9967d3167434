r"""The episodes of a ``[B, T]`` batch: whole-episode rows, or a collector's rows split into episodes.

:class:`~keys_rl.objectives.ReinforceLoss` needs whole episodes: a return is a sum to the
episode's end, and its baselines compare episodes step by step. Two layouts of ``[B, T]``
batches hold them:

* **whole-episode rows** (:meth:`~torchrl.envs.EnvBase.rollout` of full episodes,
  :func:`keys_rl.envs.rollout.rollout_episodes`): row ``b`` holds one episode from its first
  step; the steps after its first ``done`` are padding (copies of its last step, ``done``
  still True). :func:`check_episode_rows` refuses a batch that is not so, where the batch
  can tell: a row whose first step is marked as no episode's first (``is_init`` False, or
  the env's step counter above 0), or a row with a step after its first ``done`` that is
  not padding (another episode: ``done`` False again).
* **a collector's rows** (a batch holding ``("collector", "traj_ids")``, as every TorchRL
  collector writes it): row ``b`` holds env ``b``'s consecutive steps, several episodes,
  the first one possibly begun in an earlier batch and the last one possibly unfinished.
  :func:`split_episodes` cuts the rows into episodes — after every ``done``, where the
  trajectory id changes and at every marked first step — keeps each episode that starts
  in the batch and ends with ``done`` (every frame of it), and counts the frames of the
  others (dropped). An episode starts in the batch when it follows a ``done`` in its row
  or its first step is marked: ``is_init`` (TorchRL's ``InitTracker``) if the batch has
  it, else the env's step counter (``goal_count == 0``). A piece with neither (no
  ``done`` before it and no mark) is refused: it might continue an episode of which the
  batch holds nothing.

The kept episodes come back as whole-episode rows ``[E, L]``, padded like
:func:`~keys_rl.envs.rollout.rollout_episodes` pads (the last step repeated), so the loss reads
both layouts alike. :func:`split_episodes` finds the same episodes as TorchRL's
:func:`~torchrl.collectors.utils.split_trajectories` (tested).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> done = torch.tensor([[False, True, False, False, True, False]])
    >>> batch = TensorDict({"goal_count": torch.tensor([[2, 3, 0, 1, 2, 0]]), "collector": {"traj_ids": torch.tensor(
    ...     [[0, 0, 1, 1, 1, 2]])}, "next": {"done": done}}, batch_size=[1, 6])
    >>> episodes, dropped = split_episodes(batch)  # a piece of an earlier episode, one whole episode, a beginning
    >>> episodes["goal_count"].tolist(), dropped
    ([[0, 1, 2]], 3)
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.objectives.returns import valid_steps

__all__ = ["check_episode_rows", "split_episodes"]

_WHOLE_EPISODES = ("collect whole episodes (env.rollout of full episodes, keys_rl.envs.rollout.rollout_episodes), or pass "
                   f"a TorchRL collector's batch as it comes (it holds {K.TRAJ_IDS!r}: the loss then splits its rows "
                   "into episodes)")


def _rows(mask: torch.Tensor, limit: int = 5) -> list[int]:
    """The first ``limit`` row indices where ``mask [B, ...]`` holds a True (for messages)."""
    return mask.reshape(mask.shape[0], -1).any(1).nonzero().squeeze(-1)[:limit].tolist()


def _first_step_marks(batch: TensorDictBase, init_key: NestedKey, step_key: NestedKey
                      ) -> tuple[torch.Tensor | None, NestedKey | None]:
    """``([B, T] bool, key)``: which steps are marked as an episode's first (``is_init``, else step counter 0)."""
    shape = batch.shape
    init = batch.get(init_key, None)
    if init is not None:
        return init.reshape(shape).to(torch.bool), init_key
    step = batch.get(step_key, None)
    if step is not None:
        return step.reshape(shape) == 0, step_key
    return None, None


def check_episode_rows(batch: TensorDictBase, *, done_key: NestedKey = ("next", K.DONE),
                       init_key: NestedKey = K.IS_INIT, step_key: NestedKey = K.GOAL_COUNT) -> None:
    """Refuses a ``[B, T]`` batch whose rows are not one episode each from its first step (where it can tell).

    Raises:
        KeysRLError: a row starts mid-episode (its first step is marked as no episode's
            first), or holds a step after its first ``done`` that is not padding.
    """
    marks, key = _first_step_marks(batch, init_key, step_key)
    if marks is not None and not bool(marks[:, 0].all()):
        raise KeysRLError(f"ReinforceLoss: rows {_rows(~marks[:, :1])} of the [B, T] batch start mid-episode ({key!r} "
                          "marks their first step as no episode's first), and a batch without "
                          f"{K.TRAJ_IDS!r} must hold one episode per row from its first step. Fix: {_WHOLE_EPISODES}.")
    done = batch.get(done_key).reshape(batch.shape).to(torch.bool)
    after = ~valid_steps(done)  # past the row's first done
    if bool((after & ~done).any()):
        raise KeysRLError(f"ReinforceLoss: rows {_rows(after & ~done)} of the [B, T] batch go on after their first "
                          f"done with steps that are not padding (done False again: another episode), and a batch "
                          f"without {K.TRAJ_IDS!r} must hold one episode per row. Fix: {_WHOLE_EPISODES}.")


def split_episodes(batch: TensorDictBase, *, done_key: NestedKey = ("next", K.DONE), traj_key: NestedKey = K.TRAJ_IDS,
                   init_key: NestedKey = K.IS_INIT, step_key: NestedKey = K.GOAL_COUNT
                   ) -> tuple[TensorDictBase, int]:
    """The episodes of a collector's ``[B, T]`` batch that start in it and end with ``done``, as whole-episode rows.

    Args:
        batch: ``[B, T]``, row ``b`` the consecutive steps of one env (a collector's batch).
        done_key: the done flag of each transition.
        traj_key: the trajectory ids (optional: where they change, a new episode begins).
        init_key, step_key: the marks of an episode's first step (``is_init`` True; else
            the step counter at 0), read from the first of them the batch holds.

    Returns:
        ``(episodes, dropped)``: the kept episodes ``[E, L]`` in the order of their rows and
        steps, row ``e`` one episode from its first step, padded after its ``done`` with its
        last step; and the number of the batch's frames in no kept episode.

    Raises:
        KeysRLError: a piece of a row that neither follows a ``done`` nor has a marked
            first step (the batch has no ``is_init`` and no step counter), or no kept episode.
    """
    B, T = batch.shape
    done = batch.get(done_key).reshape(B, T).to(torch.bool)
    after_done = F.pad(done[:, :-1], (1, 0), value=False)
    new = after_done.clone()
    new[:, 0] = True
    traj = batch.get(traj_key, None)
    if traj is not None:
        traj = traj.reshape(B, T)
        new[:, 1:] |= traj[:, 1:] != traj[:, :-1]
    marks, _ = _first_step_marks(batch, init_key, step_key)
    if marks is None:
        unknown = new & ~after_done
        if bool(unknown.any()):
            raise KeysRLError(
                f"ReinforceLoss: the batch cannot tell whether the steps of rows {_rows(unknown)} that follow no done "
                f"(a row's first step, or a new {traj_key!r}) start an episode: it has neither {init_key!r} nor "
                f"{step_key!r}. Fix: add TorchRL's InitTracker to the env (TransformedEnv(env, InitTracker())), or "
                "collect whole episodes (env.rollout of full episodes, keys_rl.envs.rollout.rollout_episodes).")
        start = after_done
    else:
        new |= marks
        start = after_done | marks
    flat_new = new.reshape(-1)
    segment = flat_new.cumsum(0) - 1
    first = flat_new.nonzero().squeeze(-1)  # each piece's first frame (flat index)
    length = torch.bincount(segment, minlength=first.numel())
    keep = start.reshape(-1)[first] & done.reshape(-1)[first + length - 1]
    first, length = first[keep], length[keep]
    if first.numel() == 0:
        raise KeysRLError(f"ReinforceLoss: no episode both starts and ends in the [B, T] = {[B, T]} batch, so there "
                          "is nothing to learn from. Fix: collect more frames per batch (frames_per_batch of at least "
                          "B * 2 * the env's budget keeps an episode in every row), or collect whole episodes.")
    steps = torch.arange(int(length.max()), device=first.device)
    index = first[:, None] + torch.minimum(steps, (length - 1)[:, None])  # [E, L]: the last step repeated
    return batch.reshape(-1)[index], B * T - int(length.sum())
