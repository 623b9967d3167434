"""Layout cache benchmark: the held-out maps of an evaluation generated, read from the file cache, or memoised.

Run by hand (not part of the tests)::

    python benchmarks/layout_cache.py             # the paper's 100 held-out ids, 1 thread
    python benchmarks/layout_cache.py --count 20

Times, interleaved, :func:`keys_rl.world.environment` of ``env.unseen_ids`` (what every
evaluation env built without a cache does), :func:`keys_rl.envs.cache.cached_environment`
reading its file (a new process of a sweep: memo empty, file written by an earlier job)
and the same call again (the in-process memo), checks that all three give the same
tensors, and prints the medians and the ratios to generating.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import torch

from keys_rl.envs.cache import cached_environment, clear_memo
from keys_rl.world import WorldConfig, as_ontology, environment


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--count", type=int, default=100, help="held-out ids (conf/env/paper.yaml: 100)")
    p.add_argument("--reps", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    world, onto, ids = WorldConfig(), as_ontology("paper"), list(range(1000, 1000 + args.count))
    with tempfile.TemporaryDirectory() as folder:
        ref = environment(ids, world, onto)
        cached_environment(ids, world, onto, cache_dir=folder)  # writes the file
        times: dict[str, list[float]] = {"generate": [], "file cache": [], "memo": []}
        for _ in range(args.reps):
            clear_memo()
            for name, fn in (("generate", lambda: environment(ids, world, onto)),
                             ("file cache", lambda: cached_environment(ids, world, onto, cache_dir=folder)),
                             ("memo", lambda: cached_environment(ids, world, onto, cache_dir=folder))):
                t0 = time.perf_counter()
                got = fn()
                times[name].append(time.perf_counter() - t0)
                assert all(torch.equal(got[0][k], ref[0][k]) for k in ref[0].keys()) and torch.equal(got[1], ref[1])
    med = {k: statistics.median(v) * 1e3 for k, v in times.items()}
    print(f"{args.count} held-out maps (world of conf/env/paper.yaml), median of {args.reps}: "
          + ", ".join(f"{k} {v:.1f} ms" for k, v in med.items()))
    print(f"generate / file cache {med['generate'] / med['file cache']:.1f}x, "
          f"generate / memo {med['generate'] / med['memo']:.0f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
