"""Where one sweep job's time goes outside training: imports, build, evaluation, baselines, figures, files.

Run by hand (not part of the tests), as a fresh process (the import time is this process's):

    python benchmarks/job_phases.py                                  # +experiment=paper, env 0, seed 0
    python benchmarks/job_phases.py train.episodes=6400 eval.baseline_cache=null   # any overrides of the job

It runs :func:`keys_rl.train.train` on the config of ``+experiment=paper`` (``variant=scratch``
unless overridden) with the overrides given, into a temporary run directory, and wraps the
functions ``keys_rl.train`` calls for each phase with timers: the imports (``import
keys_rl.train``, torch, TorchRL, Hydra, matplotlib included), composing the config, building
envs and network, the training loop, the checkpoint, each evaluation (the learned policy and
every baseline, by set), the figure and ``metrics.json``. Seconds per phase are printed; the
rest of ``seconds_total`` is what no wrapper covers.
"""

from __future__ import annotations

import time

T0 = time.perf_counter()

import sys  # noqa: E402
import tempfile  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

import keys_rl.evaluate.run as evaluate_module  # noqa: E402
import keys_rl.train.loop as train_module  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402

IMPORTS = time.perf_counter() - T0
ROOT = Path(__file__).resolve().parent.parent
SECONDS: dict[str, float] = defaultdict(float)


def timed(name, fn, label=None):
    """``fn`` that adds its run time to ``SECONDS[name]`` (or ``SECONDS[label(*args)]``)."""
    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            SECONDS[label(*args, **kwargs) if label else name] += time.perf_counter() - t
    return wrapper


def _eval_label(policy, env_cfg, env_set, *args, **kwargs) -> str:
    who = policy if isinstance(policy, str) else "learned"
    return f"evaluate {who} ({env_set})"


def main(argv: list[str]) -> int:
    t = time.perf_counter()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["+experiment=paper", "variant=scratch", *argv])
    SECONDS["compose config"] = time.perf_counter() - t
    for name, attr in [("build", "_build"), ("training loop", "_loop"), ("checkpoint", "save_checkpoint"),
                       ("figure", "plot_curves"), ("metrics.json", "write_metrics")]:
        setattr(train_module, attr, timed(name, getattr(train_module, attr)))
    train_module.evaluate_run = timed("evaluation (all)", train_module.evaluate_run)
    evaluate_module.evaluate = timed("evaluate", evaluate_module.evaluate, _eval_label)
    with tempfile.TemporaryDirectory() as tmp:
        cfg.run_dir = str(Path(tmp) / "run")
        cfg.skip_existing = False
        cfg.resume = False
        metrics = train_module.train(cfg)
    total = max(m["seconds_total"] for m in metrics.get("agents", [metrics]))  # a stack: the last agent's
    print(f"{'imports':<40}{IMPORTS:8.2f} s")
    for name, sec in SECONDS.items():
        print(f"{name:<40}{sec:8.2f} s")
    # "evaluation (all)" holds the "evaluate ..." phases: counted once, through them
    covered = sum(v for k, v in SECONDS.items() if k not in ("compose config", "evaluation (all)"))
    print(f"{'rest of seconds_total':<40}{total - covered:8.2f} s")
    print(f"{'seconds_total (train(cfg))':<40}{total:8.2f} s; process so far {time.perf_counter() - T0:.2f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
