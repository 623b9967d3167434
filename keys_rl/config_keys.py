"""Which config keys change a run's results, and what a recorded config that lacks a later key held.

A run is skipped (``skip_existing``) or resumed only when its recorded config matches the
new one (:func:`config_diff`). Process settings (:data:`VOLATILE`: threads, the device,
directories, progress bars) change no number and are ignored; fields added to the configs
after runs were recorded count as the value those runs had (:data:`IMPLIED`), so a finished
run of an older version is still recognised; options removed since (:data:`REMOVED`) count
there at the value that gave today's behaviour. This module is the one place for these lists.

Example:
    >>> config_diff({"seed": 0, "compute": {"threads": 1}}, {"seed": 0, "compute": {"threads": 2}})
    []
"""

from __future__ import annotations

__all__ = ["IMPLIED", "LEGACY_MODES", "LOSS_MOVED", "MOVED", "PROXY_LATER", "REMOVED", "VOLATILE", "config_diff", "flatten"]

#: config fields that do not change a run's results (ignored when deciding to skip or resume it); ``threads``,
#: ``device`` and ``malloc_reuse`` are where configs recorded before the ``compute`` group held them
VOLATILE = ("compute.threads", "compute.device", "threads", "malloc_reuse", "device", "run_dir", "skip_existing",
            "resume", "train.snapshot_every", "env.cache_dir", "train.progress", "eval.progress", "proxy.progress",
            "log.logger", "log.plot", "eval.baseline_cache")

#: config fields added after runs were recorded, with the value those runs had without it: a recorded config that
#: lacks one counts as holding this value (so a finished run of an older version is still skipped or resumed)
IMPLIED = {"model.dedup_nodes": False, "loss.normalisers": "masks", "train.reuse_logits": True}

#: config fields removed since runs were recorded (issue #31: options that did not pay), with the value that computes
#: what a config without them does: a recorded config holding that value is today's run; any other value (e.g.
#: ``model.history_gate: true``) is told apart by that field
REMOVED = {"model.history_gate": False, "loss.baseline_decay": 0.9, "proxy.lr_final": None,
           "proxy.label_smoothing": 0.0, "proxy.pos_weight": 1.0}

#: proxy settings added after the first pre-trained checkpoints, with the value that gives those: a pre-training's
#: default location (:func:`keys_rl.pretrain.default_checkpoint`) hashes them only away from it, so it stays put
PROXY_LATER = {"queries_per_map": None, "merge_blank_poses": False, "weight_decay": 0.0, "ema": None}

#: REINFORCE's settings of configs recorded before they moved out of the ``loss`` group, and where they are now
#: (a recorded ``algo=ppo|a2c`` config's ``loss`` entries were not read: they are dropped)
LOSS_MOVED = {"loss.gamma": "train.gamma", "loss.baseline": "algo.baseline", "loss.entropy_coeff": "algo.entropy_coeff"}

#: keys of earlier versions that the ``compute`` group replaced, and what to write instead (the command line says so)
MOVED = {"threads": "compute.threads", "device": "compute.device",
         "deterministic_algorithms": "compute.deterministic_algorithms",
         "malloc_reuse": "always on (no key: it changes no number)",
         "model.dedup_nodes": "part of compute=fastest (the default; compute=fast without it)",
         "loss.normalisers": "part of the compute mode (visits: compute=fastest, the default; masks: compute=fast)",
         "train.reuse_logits": "part of the compute mode (false: compute=reference; true: fast, fastest)",
         **LOSS_MOVED}

#: the ``compute`` mode of a config recorded before the group existed, by its ``(model.dedup_nodes,
#: loss.normalisers, train.reuse_logits)``; any other combination matches no mode of today
LEGACY_MODES = {(False, "masks", True): "fast", (True, "visits", True): "fastest"}


def flatten(d, prefix=""):
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        out.update(flatten(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


def _upgraded(flat: dict) -> dict:
    """A flat config in today's keys: removed options at today's value dropped, a config recorded before the
    ``compute`` group given its mode (others as they are)."""
    flat = {k: v for k, v in flat.items() if k not in REMOVED or v != REMOVED[k]}
    if "loss.name" in flat:  # REINFORCE's settings where they are now (an actor-critic config's were unused)
        reinforce = flat.pop("loss.name") == "reinforce" and flat.get("algo.name", "reinforce") == "reinforce"
        for old, new in LOSS_MOVED.items():
            value = flat.pop(old, None)
            if reinforce and value is not None:
                flat[new] = value
    if "compute.name" in flat:
        return flat
    old = tuple(flat.pop(k, IMPLIED[k]) for k in ("model.dedup_nodes", "loss.normalisers", "train.reuse_logits"))
    flat["compute.name"] = LEGACY_MODES.get(old, f"recorded before compute modes: {old}")
    if "deterministic_algorithms" in flat:
        flat["compute.deterministic_algorithms"] = flat.pop("deterministic_algorithms")
    return flat


def config_diff(old: dict, new: dict) -> list[str]:
    """Dotted keys whose values differ between two resolved configs, ignoring :data:`VOLATILE`.

    A config recorded before the ``compute`` group counts as holding the mode its settings gave
    (:data:`LEGACY_MODES`; a key of :data:`IMPLIED` that it lacks counts as its value there).

    Example:
        >>> config_diff({"seed": 0, "threads": 1, "train": {"lr": 0.1}}, {"seed": 0, "threads": 2, "train": {"lr": 0.2}})
        ['train.lr']
        >>> config_diff({"train": {"gamma": 0.5}}, {"train": {"gamma": 0.5}, "compute": {"name": "fast"}})
        []
        >>> config_diff({"train": {"gamma": 0.5}}, {"train": {"gamma": 0.5}, "compute": {"name": "fastest"}})
        ['compute.name']
        >>> config_diff({"loss": {"name": "reinforce", "gamma": 0.5}}, {"train": {"gamma": 0.5}})  # moved, same value
        []
        >>> config_diff({"model": {"history_gate": False}}, {"model": {}})  # a removed option at today's value
        []
        >>> config_diff({"model": {"history_gate": True}}, {"model": {}})  # ... and at another one
        ['model.history_gate']
    """
    a, b = _upgraded(flatten(old)), _upgraded(flatten(new))
    return [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)
            and not any(k == v or k.startswith(v + ".") for v in VOLATILE)]
