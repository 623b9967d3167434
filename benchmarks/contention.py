"""Contention benchmark: the default training run on a quiet machine and with one core kept busy.

Run by hand (not part of the tests):

    python benchmarks/contention.py                      # 3 repeats, 6,400 episodes per run
    python benchmarks/contention.py --repeats 5 --episodes 12800 --json out.json
    python benchmarks/contention.py --episodes 25600 --overrides train.batch_size=512   # a large-batch run

Each run is a fresh ``python -m keys_rl.train`` process (``train.episodes=E eval.env_sets=[]
eval.baselines=[] log.plot=false``) whose training speed (episodes per second, from its
``metrics.json``) is recorded. The settings compared, each on a quiet machine and beside a
*burner* (one single-threaded busy loop, another process competing for a core, as a browser,
a CI neighbour or a second sweep job would):

* ``default``: the config as shipped (``threads: null``: every core this process may use);
* ``threads=1`` and ``threads=<cores>``;
* ``spin``: the default thread count with OpenMP's active (spinning) wait,
  ``OMP_WAIT_POLICY=ACTIVE``: what keys_rl ran with before it chose the passive wait.

Runs are interleaved (every setting once, in turn, then again), so a slow drift of a shared
machine hits all settings alike; the table gives the median episodes/s per setting and
condition, and the ratios the issue asks about: default under contention / ``threads=1``
under contention, and default quiet / the best quiet setting.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BURNER = "while True:\n    pass\n"


def settings(cores: int) -> dict[str, tuple[list[str], dict]]:
    """``{name: (overrides, environment changes)}`` of the compared settings."""
    return {
        "default": ([], {}),
        "compute.threads=1": (["compute.threads=1"], {}),
        f"compute.threads={cores}": ([f"compute.threads={cores}"], {}),
        "spin": ([], {"OMP_WAIT_POLICY": "ACTIVE"}),
    }


def train_speed(overrides: list[str], env_changes: dict, episodes: int, run_dir: Path) -> float:
    """Episodes per second of one fresh training process (all agents together for ``agents=K``)."""
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    env.update(env_changes)
    env["PYTHONPATH"] = str(ROOT)
    cmd = [sys.executable, "-m", "keys_rl.train", f"train.episodes={episodes}", "eval.env_sets=[]",
           "eval.baselines=[]", "log.plot=false", "train.progress=false", "log.logger=none", f"run_dir={run_dir}",
           "skip_existing=false", *overrides]
    subprocess.run(cmd, cwd=ROOT, env=env, check=True, capture_output=True, text=True)
    if (run_dir / "metrics.json").is_file():
        return json.loads((run_dir / "metrics.json").read_text())["training"]["episodes_per_second"]
    first_agent = sorted(run_dir.glob("agent*/metrics.json"))[0]  # agents=K: the stack's episodes of all agents
    return json.loads(first_agent.read_text())["training"]["stack_episodes_per_second"]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--episodes", type=int, default=6400)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--overrides", nargs="*", default=[], help="added to every run, e.g. train.batch_size=512")
    args = p.parse_args(argv)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    grid = settings(cores)
    speeds: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            for condition in ("quiet", "burner"):
                burner = subprocess.Popen([sys.executable, "-c", BURNER]) if condition == "burner" else None
                try:
                    for name, (overrides, env_changes) in grid.items():
                        eps = train_speed([*args.overrides, *overrides], env_changes, args.episodes, Path(tmp) / f"{r}-{condition}-{name.replace('=', '')}")
                        speeds.setdefault((name, condition), []).append(eps)
                        print(f"repeat {r}  {condition:<6}  {name:<10}  {eps:8.0f} episodes/s", flush=True)
                finally:
                    if burner is not None:
                        burner.kill()
                        burner.wait()
    med = {k: statistics.median(v) for k, v in speeds.items()}
    print(f"\nmedian episodes/s over {args.repeats} repeats, {args.episodes} episodes per run, {cores} cores")
    print(f"{'setting':<12}{'quiet':>10}{'burner':>10}")
    for name in grid:
        print(f"{name:<12}{med[(name, 'quiet')]:>10.0f}{med[(name, 'burner')]:>10.0f}")
    best_quiet = max(med[(n, "quiet")] for n in grid if n != "spin")
    ratios = {"default under contention / threads=1 under contention":
              med[("default", "burner")] / med[("compute.threads=1", "burner")],
              "default quiet / best quiet thread count": med[("default", "quiet")] / best_quiet}
    for k, v in ratios.items():
        print(f"{k}: {v:.2f}")
    if args.json:
        args.json.write_text(json.dumps({"speeds": {f"{n}|{c}": v for (n, c), v in speeds.items()},
                                         "ratios": ratios, "cores": cores}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
