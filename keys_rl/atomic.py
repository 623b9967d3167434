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
from collections.abc import Callable
from pathlib import Path

__all__ = ["atomic_write"]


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
