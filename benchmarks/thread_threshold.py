"""Threshold benchmark: one thread against every core, per update size, to place ``AUTO_THREADS_MIN_WORK``.

Run by hand (not part of the tests):

    python benchmarks/thread_threshold.py                                  # batch sizes 64..512, 2 repeats
    python benchmarks/thread_threshold.py --cases train.batch_size=128 agents=8 --repeats 3 --burner

Each case is a set of overrides of ``python -m keys_rl.train`` (``eval.env_sets=[]
eval.baselines=[] log.plot=false``); for each case, a fresh process with ``threads=1`` and
one with ``threads=<cores>`` run in turn (the order alternating between repeats), and the
script prints the episodes/s of both, the update work of the case
(:func:`keys_rl.compute.process.update_work`) and the per-repeat ratio ``cores / 1 thread``, whose
median says on which side of the threshold the case belongs: above 1, more threads pay.
``--burner`` keeps one core busy with a single-threaded loop meanwhile.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from hydra import compose, initialize_config_dir

sys.path.insert(0, str(Path(__file__).resolve().parent))
from contention import BURNER, ROOT, train_speed  # noqa: E402

from keys_rl.compute.process import available_cores, update_work  # noqa: E402


def case_work(overrides: list[str]) -> int | None:
    """:func:`update_work` of the training config with these overrides."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return update_work(compose("config", overrides=overrides))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cases", nargs="+", default=["train.batch_size=64", "train.batch_size=128",
                                                   "train.batch_size=256", "train.batch_size=512"],
                   help="one case per argument; several overrides of one case separated by ','")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--updates", type=int, default=60, help="updates per run (episodes = updates x rows)")
    p.add_argument("--burner", action="store_true")
    args = p.parse_args(argv)
    cores = available_cores()
    burner = subprocess.Popen([sys.executable, "-c", BURNER]) if args.burner else None
    rows = []
    try:
        with tempfile.TemporaryDirectory() as tmp:
            for case in args.cases:
                overrides = case.split(",")
                work = case_work(overrides)
                batch = next((int(o.split("=")[1]) for o in overrides if o.startswith("train.batch_size=")), 64)
                episodes = args.updates * batch
                speeds: dict[int, list[float]] = {1: [], cores: []}
                for r in range(args.repeats):
                    order = (1, cores) if r % 2 == 0 else (cores, 1)
                    for t in order:
                        d = Path(tmp) / f"{len(rows)}-{r}-{t}"
                        speeds[t].append(train_speed([*overrides, f"compute.threads={t}"], {}, episodes, d))
                    print(f"{case:<32} repeat {r}: 1 thread {speeds[1][-1]:7.0f}, {cores} threads "
                          f"{speeds[cores][-1]:7.0f} episodes/s", flush=True)
                ratio = statistics.median(b / a for a, b in zip(speeds[1], speeds[cores]))
                rows.append((case, work, statistics.median(speeds[1]), statistics.median(speeds[cores]), ratio))
    finally:
        if burner is not None:
            burner.kill()
            burner.wait()
    print(f"\n{'case':<32}{'work':>10}{'1 thread':>10}{f'{cores} threads':>11}{'ratio':>7}"
          f"   ({'with' if args.burner else 'no'} burner, median of {args.repeats})")
    for case, work, one, many, ratio in rows:
        print(f"{case:<32}{work:>10}{one:>10.0f}{many:>11.0f}{ratio:>7.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
