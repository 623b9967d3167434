"""Process-wide settings of the entry points: torch's thread count and glibc's allocator.

**Why the allocator.** On Linux, glibc's ``malloc`` serves a large block (above its
*mmap threshold*, 128 KiB at start) with a fresh ``mmap`` and gives it back to the kernel
with ``munmap`` when it is freed. A training update allocates and frees the same
multi-megabyte tensors (a ``[20, 1000, 64]`` hidden layer is 5 MB) dozens of times, and
every fresh mapping is zero-filled page by page on first touch (``docs/performance.md``
has the measurement).
:func:`keep_freed_memory` raises the mmap threshold to 32 MiB and stops the heap from
being trimmed, so freed blocks are reused; the numbers computed are the same (only
where the memory comes from changes), and the process's resident memory stays at its
peak instead of shrinking after it.

The same effect without this module: ``MALLOC_MMAP_THRESHOLD_=33554432
MALLOC_TRIM_THRESHOLD_=2147483647`` in the environment of the process.

Example:
    >>> import torch
    >>> applied = keep_freed_memory()  # True on Linux with glibc
    >>> set_threads(1), torch.get_num_threads()
    (1, 1)
"""

from __future__ import annotations

import ctypes
import os
import sys

import torch

from keys_rl.errors import check_int

__all__ = ["MMAP_THRESHOLD", "configure_process", "keep_freed_memory", "set_threads"]

#: blocks up to this size come from the heap and are reused after they are freed (glibc's upper limit)
MMAP_THRESHOLD = 32 * 1024 * 1024
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameter ids (malloc.h)
_applied = False


def keep_freed_memory(enabled: bool = True) -> bool:
    """Makes glibc keep freed blocks of up to :data:`MMAP_THRESHOLD` for reuse (see the module docstring).

    Returns True when the setting is in effect in this process (applied now or earlier),
    False when ``enabled`` is false or the C library is not glibc (macOS, musl, Windows:
    nothing is changed there). It cannot be undone within the process.
    """
    global _applied
    if not enabled:
        return _applied
    if _applied:
        return True
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    _applied = bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, 2**31 - 1))
    return _applied


def set_threads(threads) -> int:
    """``torch.set_num_threads``: ``threads`` (a positive int) or, for None, every core this process may use."""
    if threads is None:
        threads = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    check_int(threads, "threads", expected="a positive integer or null", fix="threads=1, or threads=null for all cores")
    torch.set_num_threads(threads)
    return threads


def configure_process(cfg) -> int:
    """What the entry points (``train``, ``evaluate``, ``pretrain``) set from their config.

    ``malloc_reuse``: :func:`keep_freed_memory`; ``threads``: :func:`set_threads`.
    Returns the thread count set.
    """
    keep_freed_memory(bool(cfg["malloc_reuse"]))
    torch.use_deterministic_algorithms(bool(cfg["deterministic_algorithms"]))
    return set_threads(cfg["threads"])
