"""``oracle_prior`` with its packed visibility edges built once per batch of maps, against building them every step.

Run by hand (not part of the tests):

    python benchmarks/prior_edges.py                  # 1000 episodes on env 0, 3 repeats, 1 thread
    python benchmarks/prior_edges.py --episodes 2000 --repeats 5

Each repeat evaluates :class:`~keys_rl.baselines.OraclePriorPolicy` as ``python -m keys_rl.evaluate
policy=oracle_prior`` does (:func:`keys_rl.evaluate.evaluate`: the train set of ``conf/env/paper.yaml``, random
start poses, batches of 1000), once with the reference form (the edges packed anew at every call, as before the
cache) and once with the cached form, in turn (ref, cached, ref, cached, ...), so a slow drift of a shared
machine hits both alike. Both must give the same metrics (checked); printed: the median seconds of each and the
median of the per-repeat ratios reference / cached.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf

from keys_rl.baselines import OraclePriorPolicy
from keys_rl.envs import landmark_edges
from keys_rl.evaluate import evaluate
from keys_rl.store.jsonio import plain
from keys_rl.baselines.paths import MAP_KEYS

ROOT = Path(__file__).resolve().parent.parent


class EveryStep(OraclePriorPolicy):
    """The reference: the packed edges built from the observation at every call (no cache)."""

    def _landmark_edges(self, tensordict):
        edges = landmark_edges(tensordict.select(*MAP_KEYS).reshape(-1))
        return edges["lm_src"], edges["lm_dst"], edges["lm_edge_mask"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = OmegaConf.load(ROOT / "conf/env/paper.yaml")
    times = {"reference": [], "cached": []}
    for _ in range(args.repeats):
        metrics = {}
        for name, cls in (("reference", EveryStep), ("cached", OraclePriorPolicy)):
            start = time.perf_counter()
            metrics[name] = json.dumps(plain(evaluate(cls(), cfg, "train", args.episodes, seed=0, batch_size=1000,
                                                      progress=False)), sort_keys=True)
            times[name].append(time.perf_counter() - start)
        assert metrics["reference"] == metrics["cached"], "the two forms disagree"
    ratios = [r / c for r, c in zip(times["reference"], times["cached"])]
    print(f"oracle_prior, {args.episodes} episodes, {args.threads} thread(s), {args.repeats} repeats")
    print(f"  reference (edges every step): {statistics.median(times['reference']):.2f} s")
    print(f"  cached (once per reset):      {statistics.median(times['cached']):.2f} s")
    print(f"  ratio reference / cached:     {statistics.median(ratios):.2f}x (per repeat: "
          + ", ".join(f"{r:.2f}" for r in ratios) + ")")


if __name__ == "__main__":
    main()
