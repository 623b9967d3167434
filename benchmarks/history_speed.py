"""Training throughput of ``+experiment=history`` against the default run (docs/history.md).

Run by hand (not part of the tests):

    python benchmarks/history_speed.py                        # 3 repeats, 1 thread: default 3,200, history 640 episodes
    python benchmarks/history_speed.py --repeats 5 --history-episodes 1280 --json out.json
    python benchmarks/history_speed.py --profile 256          # torch.profiler table of one history run instead

Every repeat trains the default config, then ``+experiment=history``, with
:func:`keys_rl.train.train` (no final evaluation): a slow drift of a shared machine hits both
alike. Printed: each arm's median episodes/s and the per-repeat ratio history / default.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from throughput import bench_train, compose, interleaved  # noqa: E402  (benchmarks/ is not a package)

HISTORY = ["+experiment=history"]


def profile(episodes: int, threads: int, rows: int = 25) -> None:
    """Prints torch.profiler's table (self CPU time) of one history training run of ``episodes``."""
    from torch.profiler import ProfilerActivity, profile as tprofile, record_function

    from keys_rl.train import train

    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose([f"train.episodes={episodes}", f"run_dir={tmp}", f"compute.threads={threads}", "eval.env_sets=[]",
                       "eval.baselines=[]", "log.plot=false", "log.logger=none", "train.progress=false",
                       "train.snapshot_every=0", *HISTORY])
        with tprofile(activities=[ProfilerActivity.CPU]) as prof, record_function("train"):
            train(cfg)
    print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows))


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--default-episodes", type=int, default=3200)
    p.add_argument("--history-episodes", type=int, default=640)
    p.add_argument("--profile", type=int, default=0, help="profile one history run of this many episodes instead")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    if args.profile:
        return profile(args.profile, args.threads)
    out = interleaved({"default": lambda: bench_train(args.default_episodes, args.threads),
                       "history": lambda: bench_train(args.history_episodes, args.threads, overrides=HISTORY)},
                      args.repeats)
    for name in ("default", "history"):
        print(f"{name:8s} {out[name]['episodes_per_s']:8.1f} episodes/s (median of {args.repeats})")
    print("history / default per repeat:", " ".join(f"{r:.3f}" for r in out["history_over_default_per_repeat"]))
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
