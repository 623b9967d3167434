"""Grid benchmark: a slice of a paper sweep run with its own command, extrapolated to the whole grid.

Run by hand (not part of the tests: a timed test fails on a loaded machine for no fault of
the code):

    python benchmarks/grid_slice.py                               # +experiment=paper, 4 jobs, joblib, 2 at once
    python benchmarks/grid_slice.py --preset paper_stacked --env-ids 0,1 --seeds 0
    python benchmarks/grid_slice.py --launcher submitit_local --fast   # the test suite's tiny 2x2 grid
    python benchmarks/grid_slice.py --extra eval.baseline_cache=/tmp/bc   # run twice: the 2nd reads the baselines

It runs ``python -m keys_rl.train -m +experiment=<preset> hydra/launcher=<launcher>
env.id=<ids> seed=<seeds> variant=<variant>`` into a temporary sweep directory, checks with
:func:`keys_rl.report.collect` that every job finished, and prints the wall time, the
seconds per job (from each run's ``metrics.json``: total and training) and the estimate for
the preset's whole grid: ``wall x grid jobs / slice jobs`` (the slice keeps the launcher's
parallelism, so the estimate does too). Jobs are Hydra's: a job of a stacked preset
(``paper_stacked``, ``agents=10``) trains 10 runs. The estimate takes every job to be like the
slice's: target-blind jobs train longer, so the whole grid is the sum over ``--variant``
slices (``scratch``, ``pretrained``, ``target_blind``), each times a third of the grid.

On a machine that other processes share, wall times say more about the neighbours than about
the code; the CPU seconds of the sweep's processes (``getrusage`` of the finished command and
its workers) do not wait for a busy core, so the script also prints them per job, and the
grid estimate they give on ``--n-jobs`` free cores: ``CPU x grid jobs / slice jobs / n-jobs``.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from keys_rl.report import collect, expected_jobs

ROOT = Path(__file__).resolve().parent.parent
#: the tiny maps and short runs of tests/test_sweep.py (a few seconds per job)
FAST = ["env.world.num_poses=60", "env.world.landmarks_min=8", "env.world.landmarks_max=24",
        "env.world.max_visibility=8", "env.world.edges_per_landmark=8", "train.episodes=64", "train.batch_size=32",
        "log.every=32", "eval.episodes=20", "eval.batch_size=20", "eval.baselines=[random,oracle]",
        "log.plot=false", "env.unseen_ids.count=2"]


def grid_size(preset: str) -> int:
    """The number of jobs of ``+experiment=<preset>``'s sweep."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=[f"+experiment={preset}"], return_hydra_config=True)
    with tempfile.TemporaryDirectory() as tmp:
        hydra = {"sweeper": {"params": OmegaConf.to_container(cfg.hydra.sweeper.params)},
                 "overrides": {"task": [f"+experiment={preset}"]}}
        OmegaConf.save(OmegaConf.create({"hydra": hydra}), Path(tmp) / "multirun.yaml")
        return len(expected_jobs(tmp))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="paper")
    p.add_argument("--launcher", default="joblib", help="joblib | submitit_local | basic")
    p.add_argument("--n-jobs", type=int, default=2, help="joblib: jobs at once")
    p.add_argument("--env-ids", default="0,1")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--variant", default="scratch")
    p.add_argument("--fast", action="store_true", help="the test suite's tiny maps and short runs")
    p.add_argument("--extra", nargs="*", default=[], help="more overrides of every job, e.g. eval.baseline_cache=DIR")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        sweep = Path(tmp) / "sweep"
        cmd = [sys.executable, "-m", "keys_rl.train", "-m", f"+experiment={args.preset}",
               f"hydra/launcher={args.launcher}", f"env.id={args.env_ids}", f"seed={args.seeds}",
               f"variant={args.variant}", f"hydra.sweep.dir={sweep}", *(FAST if args.fast else []), *args.extra]
        if args.launcher == "joblib":
            cmd.append(f"hydra.launcher.n_jobs={args.n_jobs}")
        print("$", " ".join(cmd[1:]), flush=True)
        t0, cpu0 = time.perf_counter(), _children_cpu()
        proc = subprocess.run(cmd, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True)
        wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return 1
        runs = collect(sweep).complete
        if not runs:
            print("no run finished", file=sys.stderr)
            return 1
        jobs = len(expected_jobs(sweep) or runs)  # Hydra jobs: a stacked job (agents=K) holds K runs
        per_job = sorted(r.metrics["seconds_total"] for r in runs)
        training = sorted(r.metrics["training"]["seconds"] for r in runs)
        rest = sorted(r.metrics["seconds_total"] - r.metrics["training"]["seconds"] for r in runs)
    total = grid_size(args.preset)
    print(f"{jobs} jobs ({len(runs)} runs) finished in {wall:.1f} s (wall); per run {per_job[0]:.1f}-{per_job[-1]:.1f} s, "
          f"of which training {training[0]:.1f}-{training[-1]:.1f} s, the rest (build, evaluation, files) "
          f"{rest[0]:.1f}-{rest[-1]:.1f} s")
    print(f"+experiment={args.preset}: {total} jobs -> about {wall * total / jobs / 3600:.2f} h "
          f"({wall:.1f} s x {total} / {jobs}) with this launcher, if every job were like this slice's")
    cores = args.n_jobs if args.launcher == "joblib" else 1
    print(f"CPU time of the sweep's processes: {cpu:.1f} s, {cpu / jobs:.1f} s per job -> {total} jobs on "
          f"{cores} free core(s): about {cpu * total / jobs / cores / 3600:.2f} h")
    return 0


def _children_cpu() -> float:
    """User + system CPU seconds of this process's finished children (and the processes they waited for)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


if __name__ == "__main__":
    raise SystemExit(main())
