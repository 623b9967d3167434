"""The value rules of the entry points' config keys, checked before any work starts.

:func:`check_config_values` walks :data:`RULES` (dotted key -> what the key accepts) over a
composed config and raises a :class:`~keys_rl.errors.ConfigError` that names the first key
whose value breaks its rule, what it accepts and an example override. Keys a config does not
have are skipped, so one table serves ``train``, ``evaluate`` and ``pretrain``;
:func:`keys_rl.compute.process.configure_process` calls it first thing. Rules that need two keys at
once (``train.lr_min <= train.lr``) or the code's own tables stay with the code that reads them.

Example:
    >>> from omegaconf import OmegaConf
    >>> check_config_values(OmegaConf.create({"seed": 3, "train": {"lr": 1e-3, "snapshot_every": 0}}))
    >>> check_config_values(OmegaConf.create({"seed": -1}))
    Traceback (most recent call last):
    ...
    keys_rl.errors.ConfigError: seed=-1 is invalid: expected an integer in [0, 2**63 - 1]. Fix: e.g. seed=0
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping

import torch
from omegaconf import DictConfig

from keys_rl.errors import ConfigError

__all__ = ["RULES", "check_config_values", "check_device"]

_MAX_SEED = 2**63 - 1


def _int(minimum: int, maximum: int | None = None, *, null: bool = False) -> tuple[Callable, str]:
    def ok(v):
        return (v is None and null) or (isinstance(v, int) and not isinstance(v, bool) and v >= minimum
                                        and (maximum is None or v <= maximum))
    what = (f"an integer in [{minimum}, 2**63 - 1]" if maximum == _MAX_SEED else
            "a positive integer" if minimum == 1 else f"an integer >= {minimum}")
    return ok, what + (" or null" if null else "")


def _positive_number(*, null: bool = False, zero: bool = False) -> tuple[Callable, str]:
    def ok(v):
        if v is None:
            return null
        return (isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)
                and (v >= 0 if zero else v > 0))
    return ok, ("a finite number >= 0" if zero else "a positive finite number") + (" or null" if null else "")


def _fraction() -> tuple[Callable, str]:
    return (lambda v: isinstance(v, numbers.Real) and not isinstance(v, bool) and 0 <= v <= 1), "a number in [0, 1]"


def _bool() -> tuple[Callable, str]:
    return (lambda v: isinstance(v, bool)), "true or false"


def _one_of(*names: str) -> tuple[Callable, str]:
    return (lambda v: v in names), " or ".join(names)


#: dotted key -> ((value -> accepted?), what it accepts, an example override)
RULES: dict[str, tuple[Callable, str, str]] = {
    "seed": (*_int(0, _MAX_SEED), "seed=0"),
    "eval.seed": (*_int(0, _MAX_SEED), "eval.seed=100000"),
    "compute.threads": (*_int(1, null=True), "compute.threads=1, or compute.threads=null for all cores"),
    "agents": (*_int(1), "agents=1"),
    "compute.deterministic_algorithms": (*_bool(), "compute.deterministic_algorithms=true"),
    "resume": (*_bool(), "resume=false"),
    "skip_existing": (*_bool(), "skip_existing=true"),
    "train.episodes": (*_int(1), "train.episodes=50000"),
    "train.batch_size": (*_int(1), "train.batch_size=64"),
    "train.lr": (*_positive_number(), "train.lr=3e-3"),
    "train.lr_min": (*_positive_number(zero=True), "train.lr_min=1e-4"),
    "train.lr_schedule": (*_one_of("constant", "cosine"), "train.lr_schedule=cosine"),
    "train.max_grad_norm": (*_positive_number(null=True), "train.max_grad_norm=1.0, or null for no clipping"),
    "train.snapshot_every": (*_int(0), "train.snapshot_every=5000, or 0 for no snapshots"),
    "train.progress": (*_bool(), "train.progress=false"),
    "train.gamma": (*_fraction(), "train.gamma=0.5"),
    "algo.frames_per_batch": (*_int(1), "algo.frames_per_batch=1280"),
    "algo.epochs": (*_int(1), "algo.epochs=4"),
    "algo.minibatch_size": (*_int(1), "algo.minibatch_size=320"),
    "algo.lr": (*_positive_number(), "algo.lr=1e-3"),
    "algo.max_grad_norm": (*_positive_number(null=True), "algo.max_grad_norm=1.0"),
    "algo.lmbda": (*_fraction(), "algo.lmbda=0.95"),
    "algo.entropy_coeff": (*_positive_number(zero=True), "algo.entropy_coeff=0.01"),
    "algo.critic_coeff": (*_positive_number(zero=True), "algo.critic_coeff=1.0"),
    "algo.clip_epsilon": (*_positive_number(), "algo.clip_epsilon=0.2"),
    "algo.max_seconds": (*_positive_number(null=True), "algo.max_seconds=null"),
    "algo.normalize_advantage": (*_bool(), "algo.normalize_advantage=true"),
    "algo.critic.hidden": (*_int(1), "algo.critic.hidden=64"),
    "algo.critic.share_trunk": (*_bool(), "algo.critic.share_trunk=false"),
    "log.every": (*_int(1), "log.every=1000"),
    "log.plot": (*_bool(), "log.plot=true"),
    "log.logger": (*_one_of("csv", "tensorboard", "none"), "log.logger=csv"),
    "eval.episodes": (*_int(1), "eval.episodes=1000"),
    "eval.batch_size": (*_int(1), "eval.batch_size=1000"),
    "eval.progress": (*_bool(), "eval.progress=false"),
    "eval.path": (*_bool(), "eval.path=true"),
    "eval.deterministic": (*_bool(), "eval.deterministic=false"),
}


def check_device(value, field: str = "device") -> torch.device:
    """The ``torch.device`` of ``value`` if this machine has it, else a :class:`ConfigError` naming ``field``.

    Example:
        >>> check_device("cpu")
        device(type='cpu')
        >>> check_device("tpu9")
        Traceback (most recent call last):
        ...
        keys_rl.errors.ConfigError: device='tpu9' is invalid: expected a torch device: cpu, cuda, cuda:<index> or mps. Fix: device=cpu
    """
    try:
        device = torch.device(value) if isinstance(value, str) else None
    except (RuntimeError, ValueError):
        device = None
    if device is None or device.type not in ("cpu", "cuda", "mps"):
        raise ConfigError(field, value, "a torch device: cpu, cuda, cuda:<index> or mps", f"{field}=cpu")
    if device.type == "cuda":
        if not torch.backends.cuda.is_built():
            raise ConfigError(field, value, f"a device this torch has: torch {torch.__version__} is built without "
                              "CUDA", f"{field}=cpu, or install a CUDA build of torch")
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0 or (device.index or 0) >= count:
            raise ConfigError(field, value, f"a CUDA device this machine has ({count} visible)",
                              f"{field}=cpu" + (f", or {field}=cuda:0" if count else ""))
    if device.type == "mps" and not torch.backends.mps.is_available():
        raise ConfigError(field, value, "a device this machine has (MPS is not available)", f"{field}=cpu")
    return device


_ABSENT = object()


def _get(cfg, dotted: str):
    node = cfg
    for part in dotted.split("."):
        if not isinstance(node, (Mapping, DictConfig)) or part not in node:
            return _ABSENT
        node = node[part]
    return node


def check_config_values(cfg) -> None:
    """Raises a :class:`ConfigError` for the first key of ``cfg`` that breaks its rule in :data:`RULES`, or
    ``compute.device``."""
    for key, (ok, expected, fix) in RULES.items():
        value = _get(cfg, key)
        if value is not _ABSENT and not ok(value):
            raise ConfigError(key, value, expected, f"e.g. {fix}")
    if _get(cfg, "compute.device") is not _ABSENT:
        check_device(_get(cfg, "compute.device"), "compute.device")
