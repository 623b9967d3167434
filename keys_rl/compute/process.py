"""Process-wide settings of the entry points: torch's thread count and glibc's allocator.

**Why ``threads: null`` may pick one thread.** A small update (the default run: 64 rows of
1,500 node slots) is hundreds of short operations; a second thread adds more waiting and
hand-over than it saves, and beside a busy process it waits for a core. :func:`auto_threads`
therefore uses one thread when the per-update work (:func:`update_work`: rows x node slots
x graph layers) is below :data:`AUTO_THREADS_MIN_WORK`, and every core this process may use
above it (``docs/performance.md`` has the measurements that set the threshold). The choice
depends only on the config and the process's CPU affinity, never on the current load, so the
same config and seed give the same weights on the same machine. ``threads=N`` forces N.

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

**Why no filling of new tensors.** With deterministic algorithms on, PyTorch by default
fills every tensor it allocates without initialising it (``torch.empty``, and the output of
every dtype conversion before its copy) with NaN or the largest integer, so that a read of
memory that was never written gives the same value in every run. keys_rl writes every
tensor it allocates, so the fill only costs time: a stack of 10 agents converts masks and
indices a thousand times per update (``docs/performance.md``).
:data:`FILL_UNINITIALIZED_MEMORY` turns it off; ``tests/test_runtime.py`` trains with and
without the fill and gets the same weights, bit for bit.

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

from keys_rl.config_values import check_config_values
from keys_rl.errors import check_int

__all__ = ["AUTO_THREADS_MIN_WORK", "MMAP_THRESHOLD", "auto_threads", "available_cores", "configure_process",
           "keep_freed_memory", "set_threads", "update_work"]

#: blocks up to this size come from the heap and are reused after they are freed (glibc's upper limit)
MMAP_THRESHOLD = 32 * 1024 * 1024
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # mallopt parameter ids (malloc.h)
_applied = False
#: per-update work (:func:`update_work`) from which ``threads: null`` uses every available core instead of one
AUTO_THREADS_MIN_WORK = 1_500_000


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


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity where the OS has one, else ``os.cpu_count()``)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _get(cfg, dotted: str):
    """``cfg["a"]["b"]`` for ``"a.b"`` on a dict or DictConfig, None where a key is missing."""
    for key in dotted.split("."):
        if not hasattr(cfg, "get"):
            return None
        cfg = cfg.get(key)
        if cfg is None:
            return None
    return cfg


def update_work(cfg) -> int | None:
    """Rows x node slots x graph layers of one network update of an entry point's config; None if unknown.

    Rows: ``train.batch_size x agents`` (``train``), ``proxy.batch_size x proxy.queries_per_map``
    (``pretrain``) or ``eval.batch_size`` (``evaluate``); node slots: ``env.world.num_poses +
    env.world.landmarks_max``; layers: ``model.gcn_channels`` or ``model.layers`` (1 without a model).

    Example:
        >>> update_work({"train": {"batch_size": 64}, "agents": 1,
        ...              "env": {"world": {"num_poses": 1000, "landmarks_max": 500}}, "model": {"gcn_channels": [64]}})
        96000
        >>> update_work({"threads": None}) is None
        True
    """
    nodes = (_get(cfg, "env.world.num_poses") or 0) + (_get(cfg, "env.world.landmarks_max") or 0)
    if _get(cfg, "train.batch_size") is not None:
        rows = int(_get(cfg, "train.batch_size")) * int(_get(cfg, "agents") or 1)
    elif _get(cfg, "proxy.batch_size") is not None:
        rows = int(_get(cfg, "proxy.batch_size")) * int(_get(cfg, "proxy.queries_per_map") or 1)
    else:
        rows = int(_get(cfg, "eval.batch_size") or 0)
    layers = _get(cfg, "model.gcn_channels")
    layers = len(layers) if layers is not None else int(_get(cfg, "model.layers") or 1)
    return rows * nodes * layers if rows and nodes else None


def auto_threads(work: int | None, cores: int | None = None) -> int:
    """The thread count of ``threads: null``: 1 below :data:`AUTO_THREADS_MIN_WORK`, else ``cores``.

    ``work`` is :func:`update_work` (None, unknown: every core); ``cores`` defaults to
    :func:`available_cores`.

    Example:
        >>> auto_threads(96_000, cores=2), auto_threads(1_536_000, cores=2), auto_threads(None, cores=2)
        (1, 2, 2)
    """
    cores = available_cores() if cores is None else cores
    return 1 if work is not None and work < AUTO_THREADS_MIN_WORK else cores


def set_threads(threads) -> int:
    """``torch.set_num_threads``: ``threads`` (a positive int) or, for None, every core this process may use."""
    if threads is None:
        threads = available_cores()
    check_int(threads, "compute.threads", expected="a positive integer or null", fix="compute.threads=1, or compute.threads=null for all cores")
    torch.set_num_threads(threads)
    return threads


#: ``torch.utils.deterministic.fill_uninitialized_memory`` as :func:`configure_process` sets it (see above)
FILL_UNINITIALIZED_MEMORY = False


def configure_process(threads: int | None, deterministic_algorithms: bool, cfg=None) -> int:
    """What the entry points (``train``, ``evaluate``, ``pretrain``) set from their ``compute`` settings.

    :func:`keep_freed_memory`; ``torch.use_deterministic_algorithms(deterministic_algorithms)``,
    with :data:`FILL_UNINITIALIZED_MEMORY`; :func:`set_threads`, where ``threads=None`` is
    :func:`auto_threads` of ``cfg``'s :func:`update_work` (printed, with why). Returns the
    thread count set. First of all, every value of ``cfg`` (when given) is checked against its rule
    (:func:`keys_rl.config_values.check_config_values`).
    """
    if cfg is not None:
        check_config_values(cfg)
    keep_freed_memory()
    torch.use_deterministic_algorithms(bool(deterministic_algorithms))
    torch.utils.deterministic.fill_uninitialized_memory = FILL_UNINITIALIZED_MEMORY
    if threads is None:
        work, cores = update_work(cfg), available_cores()
        threads = auto_threads(work, cores)
        print(f"compute.threads=null -> {threads} of {cores} cores (update work {work if work is not None else 'unknown'}, "
              f"more than one thread from {AUTO_THREADS_MIN_WORK}; compute.threads=N forces N)", flush=True)
    return set_threads(threads)
