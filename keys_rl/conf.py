"""Where the Hydra configs live, and the one way library code reads a config group's defaults.

keys_rl's defaults live in ``conf/`` only. Library functions that accept a partial config
(a checkpoint written before a field existed, a ``vocab`` mapping naming only its source)
fill the missing fields from the group's default file through :func:`group_defaults`, never
from a copy in code.

Example:
    >>> group_defaults("model", "gcn")["gcn_channels"]
    [64]
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import yaml

__all__ = ["CONF_DIR", "group_defaults"]

#: the repository's ``conf/`` directory (keys_rl is installed from a clone: ``pip install -e .``)
CONF_DIR = Path(__file__).resolve().parent.parent / "conf"


@lru_cache(maxsize=None)
def _load(group: str, name: str) -> dict:
    return yaml.safe_load((CONF_DIR / group / f"{name}.yaml").read_text()) or {}


def group_defaults(group: str, name: str) -> dict:
    """The fields of ``conf/<group>/<name>.yaml`` (a fresh dict: callers may change it)."""
    return dict(_load(group, name))
