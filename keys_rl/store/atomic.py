"""Files written whole or not at all: a temporary file beside the target, then an atomic rename.

A reader of the target sees the old file or the new one, never a part of one, and
processes that write the same target at once (jobs of a sweep filling a shared cache)
each write their own temporary file: the last rename wins, and every rename puts a whole
file in place.
"""

from __future__ import annotations

import contextlib
import os
import uuid
import warnings
from collections.abc import Callable
from pathlib import Path

import torch

__all__ = ["atomic_torch_save", "atomic_write", "cache_write"]

_WARNED: set[str] = set()  # cache directories already warned about (once per process)


def atomic_write(path, write: Callable[[Path], object]) -> Path:
    """Calls ``write(tmp)`` on a fresh temporary path in ``path``'s directory, then renames it to ``path``.

    The temporary name is unique to this call (process id and a random part), so
    concurrent writers never share one; ``os.replace`` is atomic on POSIX and Windows.
    If ``write`` or the rename fails, the temporary file is removed and the error raised.

    Args:
        path: the file to write (its directory is created if missing).
        write: writes the whole content to the path it is given (e.g. ``lambda p: torch.save(obj, p)``).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Example:
        >>> import tempfile
        >>> target = Path(tempfile.mkdtemp()) / "a.txt"
        >>> atomic_write(target, lambda tmp: tmp.write_text("hello")).read_text()
        'hello'
        >>> sorted(p.name for p in target.parent.iterdir())  # no temporary file left behind
        ['a.txt']
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:12]}.tmp")
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return path


def atomic_torch_save(obj, path) -> Path:
    """``torch.save(obj, path)`` through :func:`atomic_write` (checkpoints, critics, resume snapshots)."""
    return atomic_write(path, lambda tmp: torch.save(obj, tmp))


def cache_write(path, write: Callable[[Path], object], what: str, fix: str) -> bool:
    """:func:`atomic_write` for a cache file: a directory that cannot be written warns once and is skipped.

    A cache is an optimisation, so a read-only or full disk must not stop the run: the
    result is then recomputed by every process, and the warning says so and how to fix it.

    Args:
        path, write: as in :func:`atomic_write`.
        what: the cache's name in the warning (e.g. ``"layout cache"``).
        fix: the sentence that tells the user what to change.

    Returns:
        True when the file was written.

    Example:
        >>> import tempfile
        >>> cache_write(Path(tempfile.mkdtemp()) / "x.txt", lambda tmp: tmp.write_text("1"), "test cache", "")
        True
    """
    try:
        atomic_write(path, write)
        return True
    except OSError as e:
        folder = str(Path(path).parent)
        if folder not in _WARNED:
            _WARNED.add(folder)
            warnings.warn(f"{what} {folder} cannot be written ({e}); {fix}", stacklevel=3)
        return False
