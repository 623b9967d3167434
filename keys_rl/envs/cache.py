"""Environment layouts built once: :func:`keys_rl.world.environment` behind an in-process memo and a file cache.

Every job of a sweep builds the same envs: each evaluation set of each policy and baseline
makes its own :class:`~keys_rl.envs.SemanticMapEnv`, and the held-out sets generate all
``env.unseen_ids`` maps and spawn models. :func:`cached_environment` returns exactly what
:func:`~keys_rl.world.environment` returns (``tests/test_env_cache.py`` compares every
tensor with ``torch.equal``), generated at most once per process and once per cache
directory:

* **in-process memo**: the last :data:`MEMO_SIZE` results, handed out as copies (a stacked
  job evaluating ten agents, or the three evaluation sets of a run, generate nothing twice);
* **file cache**: ``<cache_dir>/<key>.pt``, with ``key`` a SHA-256 of everything the maps
  depend on (:func:`environment_key`: ids, world config, the ontology's content, the
  generator's source and the torch version), written atomically
  (:func:`keys_rl.store.atomic.atomic_write`), so concurrent jobs may fill the same cache and a
  reader never sees half a file. A file that cannot be read or does not hold its key is
  generated again and replaced; a directory that cannot be written only loses the cache.

The directory is ``env.cache_dir`` of the config (``conf/env/paper.yaml``; ``null`` turns
the file cache off): :func:`~keys_rl.envs.make_env` builds its env inside
:func:`layout_cache_dir`, and an env built directly uses the memo only.

Example:
    >>> from keys_rl.world import WorldConfig, as_ontology, environment
    >>> world, onto = WorldConfig(num_poses=40, landmarks_min=5, landmarks_max=15), as_ontology("paper")
    >>> layouts, models = cached_environment([3, 4], world, onto)
    >>> ref_layouts, ref_models = environment([3, 4], world, onto)
    >>> torch.equal(layouts["node_class"], ref_layouts["node_class"]), torch.equal(models, ref_models)
    (True, True)
"""

from __future__ import annotations

import contextlib
import hashlib
import json
from collections import OrderedDict
from collections.abc import Iterator, Sequence
from contextvars import ContextVar
from functools import lru_cache
from pathlib import Path

import torch
from tensordict import TensorDict

from keys_rl.store.atomic import cache_write
from keys_rl.world import Ontology, WorldConfig, environment, generator, ontology as ontology_module

__all__ = ["MEMO_SIZE", "cached_environment", "clear_memo", "environment_key", "layout_cache_dir"]

#: results kept in the in-process memo (the paper's 100 held-out maps take about 7 MB)
MEMO_SIZE = 16
_MEMO: OrderedDict[str, tuple[TensorDict, torch.Tensor]] = OrderedDict()
_CACHE_DIR: ContextVar[Path | None] = ContextVar("keys_rl_layout_cache_dir", default=None)
_FROM_CONTEXT = object()


@lru_cache(maxsize=1)
def _generator_version() -> str:
    """SHA-256 of the code that generates the maps (any edit to it is a new version) and the torch version."""
    h = hashlib.sha256(torch.__version__.encode())
    for module in (generator, ontology_module):
        h.update(Path(module.__file__).read_bytes())
    return h.hexdigest()


def environment_key(env_ids: Sequence[int], world: WorldConfig, ontology: Ontology) -> str:
    """The cache key of ``environment(env_ids, world, ontology)``: a SHA-256 of all it depends on.

    The ids in order, every field of ``world``, the ontology's rooms, furniture and target
    rules in order (not its name or file path), and the generator's version (its source
    code and the torch version).

    Example:
        >>> from keys_rl.world import as_ontology
        >>> a = environment_key([0, 1], WorldConfig(), as_ontology("paper"))
        >>> a == environment_key([1, 0], WorldConfig(), as_ontology("paper")), len(a)
        (False, 64)
    """
    content = {
        "ids": list(env_ids),
        "world": world.to_dict(),
        "ontology": [ontology.rooms, ontology.room_furniture, list(ontology.targets.items()),
                     list(ontology.unseen_targets.items())],
        "generator": _generator_version(),
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()


@contextlib.contextmanager
def layout_cache_dir(path) -> Iterator[Path | None]:
    """Within the block, :func:`cached_environment` reads and writes files in ``path`` (``None``: no files)."""
    path = None if path is None else Path(str(path)).expanduser()
    token = _CACHE_DIR.set(path)
    try:
        yield path
    finally:
        _CACHE_DIR.reset(token)


def clear_memo() -> None:
    """Empties the in-process memo (the file cache stays)."""
    _MEMO.clear()


def cached_environment(env_ids, world: WorldConfig, ontology: Ontology, cache_dir=_FROM_CONTEXT
                       ) -> tuple[TensorDict, torch.Tensor]:
    """:func:`keys_rl.world.environment` of ``env_ids``, from the memo, the file cache or generated.

    Args:
        env_ids: an int or a sequence of ints.
        world: the generator's config; ontology: its ontology.
        cache_dir: the file cache's directory; default: the one of the enclosing
            :func:`layout_cache_dir` (none outside one); ``None``: no files.

    Returns:
        ``(layouts [M], spawn_models [M, C, C])``, equal to ``environment``'s (fresh copies:
        callers may keep or change them).
    """
    ids = [env_ids] if isinstance(env_ids, int) else list(env_ids)
    key = environment_key(ids, world, ontology)
    if key not in _MEMO:
        folder = _CACHE_DIR.get() if cache_dir is _FROM_CONTEXT else cache_dir
        path = None if folder is None else Path(str(folder)).expanduser() / f"{key}.pt"
        found = None if path is None else _load(path, key, len(ids))
        if found is None:
            found = environment(ids, world, ontology)
            if path is not None:
                _store(path, key, *found)
        _MEMO[key] = found
        while len(_MEMO) > MEMO_SIZE:
            _MEMO.popitem(last=False)
    _MEMO.move_to_end(key)
    layouts, models = _MEMO[key]
    return layouts.clone(), models.clone()


def _load(path: Path, key: str, count: int) -> tuple[TensorDict, torch.Tensor] | None:
    """The cached ``(layouts, models)`` in ``path``, or None (missing, unreadable, or another key's)."""
    if not path.is_file():
        return None
    try:
        data = torch.load(path, weights_only=True)
        layouts = TensorDict(data["layouts"], batch_size=[count])
        models = data["models"]
        if data["key"] == key and models.shape[0] == count:
            return layouts, models
    except Exception:  # noqa: BLE001 (any damage to a cache file: generate again and replace it)
        pass
    return None


def _store(path: Path, key: str, layouts: TensorDict, models: torch.Tensor) -> None:
    payload = {"key": key, "layouts": layouts.to_dict(), "models": models}
    cache_write(path, lambda tmp: torch.save(payload, tmp), "layout cache",
                "the maps are generated in every process instead. Fix: set env.cache_dir to a writable directory, "
                "or env.cache_dir=null.")
