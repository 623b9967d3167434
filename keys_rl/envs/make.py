"""Envs from the config: :func:`make_env` builds the :class:`SemanticMapEnv` of an ``env`` config node.

An evaluation set (:data:`ENV_SETS`) names which environment ids and which targets: the
training id with its own layout and hidden model (``train``), or the held-out ids of
``env.unseen_ids`` (:func:`held_out_ids`) with the seen (``unseen_env``) or the unseen
target classes (``unseen_classes``).
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence

from tensordict import TensorDictBase

from torchrl.envs import TransformedEnv

from keys_rl.envs.cache import layout_cache_dir
from keys_rl.envs.history import HistoryFeatures
from keys_rl.envs.semantic_map import SemanticMapEnv
from keys_rl.errors import ConfigError, check_int

__all__ = ["ENV_SETS", "held_out_ids", "id_range", "make_env", "train_ids"]

#: evaluation sets: name -> (which ids, which targets)
ENV_SETS = {
    "train": ("train", "seen"),  # the training environment's own layout and P, fresh spawns
    "unseen_env": ("held_out", "seen"),  # layouts and P of held-out ids
    "unseen_classes": ("held_out", "unseen"),  # unseen targets in held-out environments
}


def id_range(ids, field: str) -> list[int]:
    """The environment ids ``start .. start + count - 1`` of a ``{start, count}`` config node.

    Args:
        ids: the node (``env.unseen_ids``, ``env.train_ids``).
        field: its dotted name, for the error message.

    Example:
        >>> id_range({"start": 1000, "count": 3}, "env.unseen_ids")
        [1000, 1001, 1002]
    """
    start, count = ids["start"], ids["count"]
    for name, v in (("start", start), ("count", count)):
        check_int(v, f"{field}.{name}", minimum=1 if name == "count" else 0,
                  expected="a non-negative integer (count >= 1)")
    return list(range(start, start + count))


def held_out_ids(env_cfg) -> list[int]:
    """The held-out environment ids of ``env_cfg.unseen_ids`` (``{start, count}``)."""
    return id_range(env_cfg["unseen_ids"], "env.unseen_ids")


def train_ids(env_cfg) -> list[int]:
    """The training environment ids: ``env_cfg.train_ids`` (``{start, count}``) if set, else ``[env_cfg.id]``."""
    ids = env_cfg.get("train_ids")
    if ids is None:
        return [env_cfg["id"]]
    return id_range(ids, "env.train_ids")


_UNSET = object()


def make_env(env_cfg, env_set: str = "train", *, batch_size: int | None = None, seed: int = 0,
             device="cpu", privileged: bool | Sequence[str] = False, fresh_layouts: bool | None = None,
             layouts: TensorDictBase | None = None, start_pose=_UNSET, travel_cost: float | None = None,
             track_path: bool = False, history: bool | None = None) -> SemanticMapEnv | TransformedEnv:
    """Builds the env of an ``env`` config node (``conf/env/*.yaml``) for one evaluation set.

    Args:
        env_cfg: mapping with ``id``, ``batch_size``, ``budget``, ``mask_visited``,
            ``fresh_layouts``, ``ontology``, ``unseen_ids``, ``world``, and optionally
            ``start_pose`` (default None), ``travel_cost`` (default 0), ``train_ids``
            (default None: the ``train`` set is ``id`` alone, see :func:`train_ids`) and
            ``cache_dir`` (the file cache of the generated layouts, :mod:`keys_rl.envs.cache`;
            default None: none, the in-process memo only), ``history``, ``history_distance``
            (default false: see ``history`` below) and ``history_window`` (default None).
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"`` (:data:`ENV_SETS`).
        batch_size, fresh_layouts, start_pose, travel_cost: override the config's values.
        layouts: fixed map layouts for the set's ids (:class:`SemanticMapEnv` ``layouts``).
        track_path: see :class:`SemanticMapEnv`.
        history: append :class:`~keys_rl.envs.history.HistoryFeatures` (None: ``env_cfg.history``);
            with ``env_cfg.history_distance`` its distance column too (the env then tracks paths), local
            to ``env_cfg.history_window`` hops when that is set.

    Returns:
        the :class:`SemanticMapEnv`, or a ``TransformedEnv`` of it with the history features.

    Example:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.load("conf/env/paper.yaml")
        >>> make_env(cfg, "unseen_env", batch_size=2).env_ids[:3]
        [1000, 1001, 1002]
    """
    if env_set not in ENV_SETS:
        raise ConfigError("eval.env_set", env_set, f"one of {list(ENV_SETS)}",
                          f"did you mean {difflib.get_close_matches(env_set, ENV_SETS, n=1) or list(ENV_SETS)}?")
    ids, targets = ENV_SETS[env_set]
    train_id = env_cfg["id"]
    check_int(train_id, "env.id", minimum=0, expected="a non-negative integer environment id", fix="e.g. env.id=7")
    held, train = held_out_ids(env_cfg), train_ids(env_cfg)
    if set(train) & set(held):
        raise ConfigError("env.train_ids" if env_cfg.get("train_ids") is not None else "env.id",
                          train_id if len(train) == 1 else train, f"ids outside the held-out range {held[0]}..{held[-1]}",
                          "pick other training ids or move env.unseen_ids.start")
    history = bool(env_cfg.get("history")) if history is None else history
    distance = history and bool(env_cfg.get("history_distance"))
    with layout_cache_dir(env_cfg.get("cache_dir")):  # the layouts of its ids: read or written there once
        env = SemanticMapEnv(
            batch_size=env_cfg["batch_size"] if batch_size is None else batch_size,
            env_id=(train[0] if len(train) == 1 else train) if ids == "train" else held,
            targets=targets,
            fresh_layouts=env_cfg["fresh_layouts"] if fresh_layouts is None else fresh_layouts,
            budget=env_cfg["budget"],
            mask_visited=env_cfg["mask_visited"],
            privileged=privileged,
            world=env_cfg["world"],
            ontology=env_cfg["ontology"],
            seed=seed,
            device=device,
            layouts=layouts,
            start_pose=env_cfg.get("start_pose") if start_pose is _UNSET else start_pose,
            travel_cost=(env_cfg.get("travel_cost") or 0.0) if travel_cost is None else travel_cost,
            track_path=track_path or distance,
        )
    window = env_cfg.get("history_window") if distance else None
    return TransformedEnv(env, HistoryFeatures(distance=distance, window=window)) if history else env
