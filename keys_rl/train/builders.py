"""What :mod:`keys_rl.train.loop` builds from a config besides the env and the actor: the loss and its schedule.
"""

from __future__ import annotations

import torch

from keys_rl.compute import Compute
from keys_rl.errors import ConfigError
from keys_rl.nn import reads_history
from keys_rl.objectives import ReinforceLoss

__all__ = ["build_loss", "check_history_config", "make_schedule"]


def check_history_config(cfg) -> None:
    """A network that reads the history features (``model.history=true``) needs them observed and a per-step forward.

    Raises:
        ConfigError: ``model.history`` without ``env.history``, or with ``agents > 1``.
    """
    if not cfg.model.get("history", False):
        return
    if not cfg.env.get("history", False):
        raise ConfigError("env.history", cfg.env.get("history"), "true with model.history=true (the network reads "
                          "the env's history features)", "add env.history=true, or +experiment=history")
    if cfg.agents != 1:
        raise ConfigError("agents", cfg.agents, "1 with model.history=true (a stack runs the logits once per episode)",
                          "agents=1")


def build_loss(cfg, actor, compute: Compute, *, groups: int = 1) -> ReinforceLoss:
    """REINFORCE's loss for a training config (``algo=reinforce``, ``conf/algo/reinforce.yaml``, with ``train.gamma``)
    in ``compute``'s form; ``groups``: agents in a stack.

    ``compute=reference`` recomputes every step's log-probability from the actor (the paper's sum as written);
    the fast modes compute the logits once per episode (exact for logits that depend on the map and the target
    only: not for a network that reads the history features) with ``compute.normalisers``.
    """
    episode_static = compute.reuse_logits and not reads_history(actor)
    algo = cfg.algo
    if algo.name != "reinforce":
        raise ConfigError("algo", algo.name, "'reinforce' for this loss (algo=ppo|a2c train with keys_rl.algos)",
                          "algo=reinforce")
    return ReinforceLoss(
        actor,
        gamma=cfg.train.gamma,
        baseline=algo.baseline,
        entropy_coeff=algo.entropy_coeff,
        episode_static=episode_static,
        groups=groups,
        normalisers=compute.normalisers if episode_static else "masks",
    )


def make_schedule(tc, optim, updates: int):
    """The learning-rate schedule of ``train.lr_schedule`` (None: constant)."""
    kind = tc.lr_schedule
    if kind in (None, "constant"):
        return None
    if kind != "cosine":
        raise ConfigError("train.lr_schedule", kind, "constant or cosine", "train.lr_schedule=cosine")
    lr_min = float(tc.lr_min)
    if not 0.0 <= lr_min <= float(tc.lr):
        raise ConfigError("train.lr_min", tc.lr_min, f"a learning rate in [0, train.lr={tc.lr}]", "train.lr_min=1e-4")
    return torch.optim.lr_scheduler.CosineAnnealingLR(optim, T_max=max(updates, 1), eta_min=lr_min)
