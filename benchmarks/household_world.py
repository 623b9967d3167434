"""Cost of the household world against the paper's: training episodes per second, in one process.

Run by hand (not part of the tests):

    python benchmarks/household_world.py                 # 2048 episodes per run, 3 repeats, 1 thread
    python benchmarks/household_world.py --episodes 4096 --repeats 5

Four training configs (``keys_rl.train.train(cfg)``, no final evaluation) run in turn, a, b, c, d,
a, b, c, d, ...: the default (paper world, env 0), the same on the household ontology
(``env.ontology=household@fold0of5``: 10 rooms, 52 furniture classes, 193 training objects, the
same map size), ``+experiment=generalist`` (the paper's ontology on fresh 250-pose layouts over 1000
hidden models) and ``+experiment=household`` (the same regime on the household ontology).
Printed: the median episodes/s of each and its ratio to the paper world's (median of the
per-repeat ratios, so a drift of a shared machine hits all sides alike).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hydra import compose, initialize_config_dir  # noqa: E402

from keys_rl.train import train  # noqa: E402

CONFIGS = {
    "paper world (default)": [],
    "household ontology, paper-size maps": ["env.ontology=household@fold0of5"],
    "+experiment=generalist (paper ontology)": ["+experiment=generalist"],
    "+experiment=household": ["+experiment=household"],
}


def run_once(overrides: list[str], episodes: int, threads: int) -> float:
    with tempfile.TemporaryDirectory() as tmp, initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[*overrides, f"train.episodes={episodes}", "eval.env_sets=[]",
                                           "eval.baselines=[]", "log.plot=false", "train.progress=false",
                                           f"run_dir={tmp}/run", f"compute.threads={threads}", "train.snapshot_every=0",
                                           "env.cache_dir=null"])
        start = time.perf_counter()
        train(cfg)
        return episodes / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=2048)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    rates = {name: [] for name in CONFIGS}
    for _ in range(args.repeats):
        for name, overrides in CONFIGS.items():
            rates[name].append(run_once(overrides, args.episodes, args.threads))
    base = rates["paper world (default)"]
    print(f"{args.episodes} training episodes per run, {args.repeats} repeats, {args.threads} thread(s)")
    print(f"{'config':40s} {'episodes/s':>11s} {'÷ paper':>8s}")
    for name, r in rates.items():
        ratio = statistics.median(a / b for a, b in zip(r, base))
        print(f"{name:40s} {statistics.median(r):11.0f} {ratio:8.2f}")


if __name__ == "__main__":
    main()
