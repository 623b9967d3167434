"""The checks of :class:`~keys_rl.envs.SemanticMapEnv`'s arguments and actions, each error saying how to fix it."""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from torch import Tensor

from keys_rl import keys as K
from keys_rl.errors import ConfigError, KeysRLError, check_int
from keys_rl.masks import host_reads_are_cheap
from keys_rl.world import Ontology

__all__ = ["check_actions", "check_compact", "check_path_args", "check_sizes", "checked_layouts", "privileged_keys"]

#: the map entries a layout must have
LAYOUT_KEYS = (K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK)
_ONE_DIM = "a positive integer B, or [B] (the env's batch has one dimension)"


def check_seed(seed) -> int:
    """``seed`` as an ``int``: an env's episodes are those of its seed, so one must be given (not None, not a bool).

    Raises:
        ConfigError: ``seed`` is not an integer.

    Example:
        >>> check_seed(3)
        3
        >>> check_seed(None)
        Traceback (most recent call last):
        ...
        keys_rl.errors.ConfigError: seed=None is invalid: expected an integer (the seed of the env's episodes). Fix: ...
    """
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ConfigError("seed", seed, "an integer (the seed of the env's episodes)",
                          "pass seed=<int>, e.g. seed=0; for the workers of a SerialEnv/ParallelEnv, call set_seed(<int>) "
                          "on the batched env (worker k gets a seed of its own) or give each factory its own seed")
    return int(seed)


def check_sizes(batch_size, budget) -> int:
    """The number of rows ``B`` of ``batch_size``, checked with ``budget``.

    ``batch_size`` is given as TorchRL accepts it: ``8``, ``[8]``, ``(8,)`` or ``torch.Size([8])`` (the env's
    batch is one-dimensional); ``budget`` is a positive integer.

    Raises:
        ConfigError: a batch size of another shape or not positive, or a budget that is not a positive integer.

    Example:
        >>> check_sizes(8, 10), check_sizes([8], 10), check_sizes(torch.Size([8]), 10)
        (8, 8, 8)
        >>> check_sizes([2, 3], 10)
        Traceback (most recent call last):
        ...
        keys_rl.errors.ConfigError: env.batch_size=[2, 3] is invalid: expected a positive integer B, or [B] (the env's batch has one dimension). Fix: e.g. env.batch_size=64; for B x K episodes use batch_size=B*K, or a SerialEnv/ParallelEnv of K envs
    """
    fix = "e.g. env.batch_size=64; for B x K episodes use batch_size=B*K, or a SerialEnv/ParallelEnv of K envs"
    rows = batch_size
    if isinstance(batch_size, Sequence) and not isinstance(batch_size, str):
        if len(batch_size) != 1:
            raise ConfigError("env.batch_size", list(batch_size), _ONE_DIM, fix)
        rows = batch_size[0]
    check_int(rows, "env.batch_size", expected=_ONE_DIM, fix=fix)
    check_int(budget, "env.budget", expected="a positive integer number of goals", fix="the paper uses env.budget=10")
    return rows


def check_compact(compact, fresh_layouts: bool) -> bool:
    """``compact``, checked: a bool, and only with fixed layouts (a ``map_id`` indexes the env's map bank)."""
    if not isinstance(compact, bool):
        raise ConfigError("env.compact", compact, "true or false")
    if compact and fresh_layouts:
        raise ConfigError("env.compact", True, "false with fresh_layouts=True (every episode draws a new map, so "
                          "there is no bank of maps to index)", "set env.fresh_layouts=false or env.compact=false")
    return compact


def privileged_keys(privileged: bool | Sequence[str]) -> tuple[str, ...]:
    """The privileged observations asked for: all of them (True), none (False) or the ones named."""
    if isinstance(privileged, bool):
        return tuple(K.PRIVILEGED_KEYS) if privileged else ()
    keys = tuple(privileged)
    if [k for k in keys if k not in K.PRIVILEGED_KEYS]:
        raise ConfigError("privileged", list(privileged), f"True, False or a subset of {list(K.PRIVILEGED_KEYS)}")
    return keys


def checked_layouts(layouts: TensorDictBase, env_ids: list[int], ontology: Ontology, fresh_layouts: bool
                    ) -> TensorDictBase:
    """The fixed ``layouts [M]`` given for ``env_ids``, checked; one layout for several ids is expanded to each.

    Class ids beyond ``ontology``'s classes are a map's extra classes (:mod:`keys_rl.world.maps`): kept, never
    spawn sites (:func:`keys_rl.world.spawn.landmark_probs`); a policy needs a class table that covers them.
    """
    missing = [k for k in LAYOUT_KEYS if k not in layouts.keys()]
    if missing:
        raise KeysRLError(f"layouts lack the keys {missing}; build them with SemanticMap.to_layout().")
    if fresh_layouts:
        raise ConfigError("env.fresh_layouts", True, "false when fixed layouts are given", "set env.fresh_layouts=false")
    M = layouts.batch_size[0]
    if M not in (1, len(env_ids)):
        raise ConfigError("env_id", env_ids, f"1 or {M} ids for {M} layouts (one hidden model per layout)")
    if M == 1 and len(env_ids) > 1:
        layouts = layouts.expand(len(env_ids)).clone()
    return layouts


def check_path_args(start_pose, travel_cost, track_path, *, num_poses: int, pose_mask: Tensor | None
                    ) -> tuple[int | str | None, float, bool]:
    """Checks the env's path arguments; returns ``(start_pose, float(travel_cost), track_path)``.

    ``pose_mask``: ``[M, N]`` the fixed layouts' pose nodes, or ``None`` for fresh layouts
    (whose poses are the slots ``[0, num_poses)``).

    Raises:
        ConfigError: with the value and how to fix it.
    """
    if not isinstance(track_path, bool):
        raise ConfigError("env.track_path", track_path, "true or false")
    number = isinstance(travel_cost, (int, float)) and not isinstance(travel_cost, bool)
    if not number or not math.isfinite(travel_cost) or travel_cost < 0:
        raise ConfigError("env.travel_cost", travel_cost, "a finite number >= 0 (reward -= travel_cost * distance)",
                          "e.g. env.travel_cost=0.01, or 0 for the paper's reward")
    if start_pose is None or start_pose == "random":
        return start_pose, float(travel_cost), track_path
    fix = ("env.start_pose=random, env.start_pose=null, or the node index of a pose (for the pose ids of a map "
           "file: SemanticMap.pose_index(id))")
    if isinstance(start_pose, bool) or not isinstance(start_pose, int):
        raise ConfigError("env.start_pose", start_pose, "null, 'random' or a pose node index (an integer)", fix)
    if pose_mask is None:
        ok, what = 0 <= start_pose < num_poses, f"a pose node index in [0, {num_poses})"
    else:
        ok = 0 <= start_pose < pose_mask.shape[-1] and bool(pose_mask[:, start_pose].all())
        what = "the node index of a pose in every layout"
    if not ok:
        raise ConfigError("env.start_pose", start_pose, what, fix)
    return start_pose, float(travel_cost), track_path


def check_actions(mask: Tensor, action: Tensor, played: Tensor | None) -> None:
    """Raises unless ``mask [B, N]`` (the last observation's) allows every action ``[B, 1]`` of the rows
    ``played [B]`` (None: every row). Off the CPU the check runs on the device, without a message.

    Raises:
        KeysRLError: names the rows and actions, and how to sample allowed ones.
    """
    allowed = mask.gather(1, action)
    if played is not None:  # rows that do not play this step may hold any action
        allowed = allowed | ~played[:, None]
    if not host_reads_are_cheap(allowed):  # checked on the device, without waiting for it (no message)
        torch._assert_async(allowed.all())
    elif not allowed.all():
        bad = (~allowed.squeeze(1)).nonzero().squeeze(-1)[:5].tolist()
        raise KeysRLError(
            f"actions {action.squeeze(1)[bad].tolist()} in batch rows {bad} are masked out by "
            "'action_mask' (landmark or already visited pose). Sample actions with the mask, "
            "e.g. MaskedCategorical(logits, mask=td['action_mask'])."
        )
