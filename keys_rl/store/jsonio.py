"""Plain, JSON-safe values for the files a run writes (``metrics.json``, checkpoints' config fields).

Example:
    >>> from omegaconf import OmegaConf
    >>> plain({"a": (1, 2), 3: float("nan"), "cfg": OmegaConf.create({"x": [1]})})
    {'a': [1, 2], '3': None, 'cfg': {'x': [1]}}
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

from omegaconf import DictConfig, ListConfig, OmegaConf

__all__ = ["plain"]


def plain(value):
    """``value`` as plain dicts (str keys), lists, str and numbers; non-finite floats become None.

    OmegaConf nodes are resolved, tuples become lists, paths become strings: the result
    can be written with ``json.dump`` (strict JSON has no NaN) and loaded by
    ``torch.load(..., weights_only=True)``.
    """
    if isinstance(value, (DictConfig, ListConfig)):
        value = OmegaConf.to_container(value, resolve=True)
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value
