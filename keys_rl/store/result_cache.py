"""Results that every job of a sweep would compute alike, computed once per cache directory.

The baselines of a sweep (random, the oracles) play the same evaluation episodes in every
job of an env id: the episodes depend on the env config, the evaluation set, the episode
count, the evaluation seed and the batch size, never on the training seed or the agent's
variant. :func:`cached_result` stores such a result (a JSON-able dict) as
``<cache_dir>/<key>.json``, with ``key`` a SHA-256 of the spec that determines it and of
:func:`code_version` (the source of every ``keys_rl`` module and the torch version: an edit
anywhere in the package is a new key, so a cached result is never one of other code).
Files are written with :func:`keys_rl.store.atomic.atomic_write`: jobs running at once may fill
the same entry (each computes it; the last rename wins, and all wrote the same result), and
a reader never sees half a file. A file that cannot be read or holds another key is
computed again and replaced; a directory that cannot be written only loses the cache.

Example:
    >>> import tempfile
    >>> calls = []
    >>> def compute():
    ...     calls.append(1)
    ...     return {"success_rate": 0.5}
    >>> folder = tempfile.mkdtemp()
    >>> cached_result(folder, {"baseline": "oracle", "seed": 1}, compute)
    {'success_rate': 0.5}
    >>> cached_result(folder, {"baseline": "oracle", "seed": 1}, compute), len(calls)  # read from the file
    ({'success_rate': 0.5}, 1)
    >>> cached_result(None, {"baseline": "oracle", "seed": 1}, compute), len(calls)  # no cache: computed
    ({'success_rate': 0.5}, 2)
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

import torch

from keys_rl.store.atomic import cache_write
from keys_rl.store.jsonio import plain

__all__ = ["cached_result", "code_version", "result_key"]

_PACKAGE = Path(__file__).resolve().parent.parent  # the keys_rl package


@lru_cache(maxsize=1)
def code_version() -> str:
    """SHA-256 of every ``keys_rl`` source file (by path and content) and the torch version."""
    h = hashlib.sha256(torch.__version__.encode())
    for path in sorted(_PACKAGE.rglob("*.py")):
        h.update(str(path.relative_to(_PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def result_key(spec: dict) -> str:
    """The cache key of ``spec`` (any JSON-able dict, key order irrelevant) with this code's version."""
    text = json.dumps({"spec": plain(spec), "code": code_version()}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def cached_result(cache_dir, spec: dict, compute: Callable[[], dict]) -> dict:
    """``compute()``, or the result stored for ``spec`` in ``cache_dir`` (``None``: no cache, always computed).

    Args:
        cache_dir: the cache's directory (``~`` expanded, created when first written) or None.
        spec: everything the result depends on besides the code (e.g. the env config, the
            evaluation set, episodes, seed and batch size, the baseline's name).
        compute: makes the result: a dict of JSON values (:func:`keys_rl.store.jsonio.plain` is applied).

    Returns:
        With a cache, the result as JSON gives it back (lists for tuples), the same whether
        computed or read; without one, ``compute()``'s dict itself.
    """
    if cache_dir is None:
        return compute()
    key = result_key(spec)
    path = Path(str(cache_dir)).expanduser() / f"{key}.json"
    try:
        stored = json.loads(path.read_text())
        if stored.get("key") == key:
            return stored["result"]
    except (OSError, ValueError, AttributeError, KeyError):  # missing or damaged: compute it again
        pass
    result = json.loads(json.dumps(plain(compute())))
    text = json.dumps({"key": key, "spec": plain(spec), "result": result})
    cache_write(path, lambda tmp: tmp.write_text(text), "result cache",
                "every job computes its baselines. Fix: set eval.baseline_cache to a writable directory, or "
                "eval.baseline_cache=null.")
    return result
