"""What :mod:`keys_rl.train.loop` builds from a config besides the env and the actor: the loss and its schedule.
"""

from __future__ import annotations

import torch

from keys_rl.errors import ConfigError
from keys_rl.nn import reads_history
from keys_rl.objectives import ReinforceLoss

__all__ = ["build_loss", "check_history_config", "make_schedule"]


def check_history_config(cfg) -> None:
    """A network that reads the history features (``model.history=true``) needs them observed and a per-step forward.

    Raises:
        ConfigError: ``model.history`` without ``env.history``, with ``train.reuse_logits`` (the once-per-episode
            logits cache would be wrong: the logits change every step) or with ``agents > 1``.
    """
    if not cfg.model.get("history", False):
        return
    if not cfg.env.get("history", False):
        raise ConfigError("env.history", cfg.env.get("history"), "true with model.history=true (the network reads "
                          "the env's history features)", "add env.history=true, or +experiment=history")
    if cfg.train.reuse_logits:
        raise ConfigError("train.reuse_logits", cfg.train.reuse_logits,
                          "false with model.history=true: the logits change every step, so they cannot be computed "
                          "once per episode", "add train.reuse_logits=false, or +experiment=history")
    if cfg.agents != 1:
        raise ConfigError("agents", cfg.agents, "1 with model.history=true (a stack runs the logits once per episode)",
                          "agents=1")


def build_loss(loss_cfg, actor, horizon: int, groups: int = 1) -> ReinforceLoss:
    """The loss of a ``loss`` config node (``conf/loss/reinforce.yaml``); ``groups``: agents in a stack."""
    if loss_cfg.name != "reinforce":
        raise ConfigError("loss.name", loss_cfg.name, "'reinforce' for keys_rl.train", "loss=reinforce")
    return ReinforceLoss(
        actor,
        gamma=loss_cfg.gamma,
        baseline=loss_cfg.baseline,
        baseline_decay=loss_cfg.baseline_decay,
        entropy_coeff=loss_cfg.entropy_coeff,
        horizon=horizon,
        # GCNPolicyNet's logits depend only on the map and the target, unless it reads the history features
        episode_static=not reads_history(actor),
        groups=groups,
        normalisers=loss_cfg.normalisers,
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
