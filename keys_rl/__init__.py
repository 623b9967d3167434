"""keys_rl: object-centric navigation policies on semantic graph maps, on TorchRL.

First public implementation of "Where are the Keys? Learning Object-Centric Navigation
Policies on Semantic Maps with Graph Convolutional Networks" (Suenderhauf, 2020).

Importing keys_rl before torch sets ``OMP_WAIT_POLICY=PASSIVE`` unless the environment
already sets it: OpenMP's idle threads then sleep instead of spinning while they wait for
work. keys_rl's updates are many small parallel regions; with spinning waiters, a process
that shares a core with any other busy process runs many times slower (a stalled waiter
holds the core the working thread needs), while with passive waiters it runs about as fast
as with one thread (``benchmarks/contention.py``, figures in ``docs/performance.md``). The
wait policy changes no number computed. OpenMP reads it once, when torch loads it: a
program that imports torch first keeps its own policy (set ``OMP_WAIT_POLICY=PASSIVE`` in
its environment, or pass ``threads=1``).
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch is imported below (see the docstring)

from keys_rl.envs import SemanticMapEnv  # noqa: E402
from keys_rl.world import Ontology, WorldConfig  # noqa: E402

__all__ = ["SemanticMapEnv", "Ontology", "WorldConfig"]
__version__ = "0.1.0"
