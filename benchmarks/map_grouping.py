"""Map grouping benchmark: :func:`keys_rl.nn.layout_groups` against sort-based grouping of the same rows.

Run by hand (not part of the tests)::

    python benchmarks/map_grouping.py            # paper-sized maps, 1 thread

For batches shaped like training (64 rows, one map), a stack (192 rows, 3 maps) and an
evaluation wave (1000 rows over 100 held-out maps), it times ``layout_groups`` (integer
hash, every row checked against its group's first row) and ``torch.unique(rows, dim=0)``
on the same rows concatenated as int64 (exact too, by sorting), interleaved, and prints
the median of each and their ratio. Both must find the same groups (checked).
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from keys_rl import keys as K
from keys_rl.nn import layout_groups
from keys_rl.world import WorldConfig, as_ontology, environment

CASES = ((64, 1), (192, 3), (1000, 100))  # (rows, distinct maps)


def sort_groups(node_class, edge_index, edge_mask):
    """The groups of equal rows by sorting: ``torch.unique(dim=0)`` of the rows as int64."""
    B = node_class.shape[0]
    rows = torch.cat([t.reshape(B, -1).to(torch.int64) for t in (node_class, edge_index, edge_mask)], 1)
    return torch.unique(rows, dim=0, return_inverse=True)[1]


def timed(fn, reps: int) -> list[float]:
    out = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--reps", type=int, default=7)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    layouts, _ = environment(list(range(100)), WorldConfig(), as_ontology("paper"))
    for rows, maps in CASES:
        td = layouts[torch.arange(rows) % maps]
        if maps == 1:  # a fixed training layout arrives as broadcast views of one map
            td = layouts[:1].expand(rows)
        x = (td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK])
        got, ref = layout_groups(*x), sort_groups(*x)
        inverse = got[1]
        assert torch.equal(inverse[None] == inverse[:, None], ref[None] == ref[:, None]), "different groups"
        a, b = [], []
        for _ in range(args.reps):  # interleaved: A, B, A, B, ...
            a += timed(lambda: layout_groups(*x), 1)
            b += timed(lambda: sort_groups(*x), 1)
        ma, mb = statistics.median(a) * 1e3, statistics.median(b) * 1e3
        print(f"{rows:5d} rows, {maps:3d} maps, {x[0].shape[1] + x[1][0].numel() + x[2][0].numel()} entries per row: "
              f"layout_groups {ma:7.2f} ms, sort-based {mb:7.2f} ms, ratio {mb / ma:5.1f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
