"""Training snapshots: everything needed to continue a killed run with the same numbers.

A snapshot (``<run_dir>/resume.pt``) holds the network, the optimiser and the loss's
buffers, the learning-rate schedule, the torch RNG state that samples actions, the env's
generator and episode counters, and the loop's counters, curve and log window. Every
update starts with a full reset of the training env, so these are the whole state: a run
killed at any moment and resumed (``resume=true``) from its last snapshot ends with the
same weights as an uninterrupted run (CPU, same seed; ``tests/test_resume.py`` kills a
real process). The PPO/A2C loop (:mod:`keys_rl.algos`) snapshots at a collection-batch
boundary, with episodes running: it adds the critic and those episodes' state as ``extra``.
Files are written to a temporary name and renamed, so a kill during a
write leaves the previous snapshot intact; they load with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import torch

from keys_rl.store.atomic import atomic_torch_save
from keys_rl.errors import KeysRLError

SNAPSHOT = "resume.pt"
#: loss buffers of snapshots written before issue #31 removed ``loss.baseline=running_mean`` (its running average of
#: the returns; unused by every other baseline), skipped when such a snapshot is restored
REMOVED_LOSS_STATE = ("running_return", "running_weight")


def save_snapshot(run_dir: Path, *, actor, optim, loss_fn, schedule, env, update: int, done_eps: int,
                  curve: list, window: dict | list, config: dict | None = None, generators=None,
                  extra: dict | None = None) -> Path:
    """Writes ``<run_dir>/resume.pt``.

    ``generators``: the per-agent action generators of a stack (:mod:`keys_rl.envs.stack`);
    ``None``: actions come from the global torch RNG. A stack's env (``rng_state()``)
    stores every member's generator and counters. ``extra``: more loop state (tensors,
    numbers, nested dicts), handed back by :func:`load_snapshot` as ``"extra"``; the
    actor-critic loop (:mod:`keys_rl.algos`) stores its critic and running episodes there.
    """
    stack = hasattr(env, "rng_state")
    return atomic_torch_save({
        "update": update, "done_eps": done_eps, "curve": curve, "window": window,
        "config": json.dumps(config, default=str),
        "actor": actor.state_dict(), "optim": optim.state_dict(), "loss": loss_fn.state_dict(),
        "schedule": schedule.state_dict() if schedule is not None else None,
        "torch_rng": torch.get_rng_state() if generators is None else [g.get_state() for g in generators],
        "env_rng": env.rng_state() if stack else env._rng.get_state(),
        "env_episodes": None if stack else env._episodes.cpu(), "extra": extra,
        "env_start_rng": [m._start_rng.get_state() for m in _members(env)],
    }, Path(run_dir) / SNAPSHOT)


def _members(env) -> list:
    """The :class:`~keys_rl.envs.SemanticMapEnv` s of ``env`` (a stack's members, or the env itself)."""
    return list(getattr(env, "members", [env]))


def load_snapshot(run_dir: Path, *, actor, optim, loss_fn, schedule, env,
                  accept: Callable[[dict], bool] | None = None, generators=None) -> dict | None:
    """Restores a snapshot into the given objects; returns the loop state, or None if there is none.

    ``accept(config)`` sees the config the snapshot was written with; a snapshot it rejects
    (another config in the same run directory) is ignored with a message, and training
    starts over.
    """
    path = Path(run_dir) / SNAPSHOT
    if not path.is_file():
        return None
    try:
        s = torch.load(path, weights_only=True)
        if accept is not None and not accept(json.loads(s.get("config") or "null") or {}):
            print(f"{path} was written by another config: starting over", flush=True)
            return None
        actor.load_state_dict(s["actor"])
        optim.load_state_dict(s["optim"])
        loss_fn.load_state_dict({k: v for k, v in s["loss"].items() if k not in REMOVED_LOSS_STATE})
    except Exception as err:  # noqa: BLE001 - any failure here is a bad or foreign snapshot
        raise KeysRLError(f"the training snapshot {path} cannot be restored ({err}). Fix: delete it to start "
                          "the run over, or resume with the config it was written with.") from None
    if schedule is not None and s["schedule"] is not None:
        schedule.load_state_dict(s["schedule"])
    if generators is None:
        torch.set_rng_state(s["torch_rng"])
    else:
        for g, state in zip(generators, s["torch_rng"], strict=True):
            g.set_state(state)
    if hasattr(env, "set_rng_state"):
        env.set_rng_state(s["env_rng"])
    else:
        env._rng.set_state(s["env_rng"])
        env._episodes = s["env_episodes"].to(env._episodes.device)
    for m, state in zip(_members(env), s.get("env_start_rng") or [], strict=False):  # (absent in older snapshots)
        m._start_rng.set_state(state)  # the random start poses (env.start_pose=random) continue as uninterrupted
    return {k: s.get(k) for k in ("update", "done_eps", "curve", "window", "extra")}
