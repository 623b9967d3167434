"""Transfer benchmark: how fast navigation training reaches a success rate from each recipe's checkpoints.

Run by hand (not part of the tests):

    python benchmarks/pretrain_transfer.py --recipe paper=proxy=paper --recipe fast_transfer=proxy=fast_transfer
    python benchmarks/pretrain_transfer.py --recipe wd03="proxy=fast_transfer proxy.weight_decay=0.3" \\
        --checkpoints 0,1,2 --seeds 0,1,2 --episodes 6000 --out /tmp/transfer

A recipe is ``NAME=OVERRIDES`` (Hydra overrides of ``conf/pretrain.yaml``). For every recipe
and checkpoint seed C, :func:`keys_rl.pretrain.pretrain` writes ``<out>/<name>/ckpt<C>.pt``
(``seed=C``, ``threads=1``; reused if present), then for every training seed S a run of
``+experiment=pretrained pretrained=<that checkpoint>`` (the fine-tuning recipe users get)
trains ``--episodes`` episodes on env ``--env-id`` with no final evaluation
(``scripts/pretraining_speedup.py``'s runner). Printed per recipe: the pre-training loop's
seconds and held-out AUC / R-precision (means over checkpoints), and the episodes to first
reach ``--threshold`` success (moving mean over 3 curve points; runs that never reach it
count as the episodes they trained, the last curve point: ``--episodes`` rounded up to whole
updates, so never above a run that reaches it), per checkpoint and overall, with the number of runs that reach it.
The criterion of ``docs/pretraining.md``: equal proxy metrics do not mean equal transfer.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "scripts"))
from pretraining_speedup import first_reach, run  # noqa: E402

from keys_rl.pretrain import pretrain  # noqa: E402


def checkpoint(name: str, overrides: list[str], seed: int, out: Path) -> tuple[Path, dict]:
    """The recipe's checkpoint of pre-training seed ``seed`` and its ``pretrain_metrics.json``."""
    path = out / name / f"ckpt{seed}" / "policy.pt"
    metrics_file = path.parent / "pretrain_metrics.json"
    if not metrics_file.is_file():
        with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
            cfg = compose("pretrain", overrides=[*overrides, f"seed={seed}", "compute.threads=1", f"output={path}",
                                                 "proxy.progress=false"])
        pretrain(cfg)
    return path, json.loads(metrics_file.read_text())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--recipe", action="append", default=[], metavar="NAME=OVERRIDES")
    p.add_argument("--checkpoints", default="0,1,2")
    p.add_argument("--seeds", default="0,1,2")
    p.add_argument("--episodes", type=int, default=6000)
    p.add_argument("--env-id", type=int, default=0)
    p.add_argument("--threshold", type=float, default=0.9)
    p.add_argument("--out", type=Path, default=Path("outputs/pretrain_transfer"))
    args = p.parse_args(argv)
    recipes = (dict(r.split("=", 1) for r in args.recipe)
               or {"paper": "proxy=paper", "fast_transfer": "proxy=fast_transfer"})
    ckpts, seeds = [int(c) for c in args.checkpoints.split(",")], [int(s) for s in args.seeds.split(",")]
    summary = {}
    for name, overrides in recipes.items():
        reach, trained, loop, auc, rprec = {}, {}, [], [], []
        for c in ckpts:
            path, pm = checkpoint(name, overrides.split(), c, args.out)
            loop.append(pm["seconds"])
            auc.append(pm["after"]["auc"])
            rprec.append(pm["after"]["r_precision"])
            runner = argparse.Namespace(out=args.out / name / f"finetune{c}", episodes=args.episodes, threads=1,
                                        env_id=args.env_id, pretrained_override=[f"pretrained={path}",
                                                                                 "eval.env_sets=[]",
                                                                                 "eval.baselines=[]", "log.plot=false"])
            curves = [run("pretrained", s, runner)["curve"] for s in seeds]
            reach[c] = [first_reach(curve, args.threshold) for curve in curves]
            trained[c] = [curve[-1]["episodes"] for curve in curves]
            print(f"{name} checkpoint {c}: episodes to {args.threshold}: {reach[c]}", flush=True)
        flat = [r if r is not None else n for c in ckpts for r, n in zip(reach[c], trained[c])]
        hit = sum(r is not None for rs in reach.values() for r in rs)
        summary[name] = {"overrides": overrides, "episodes_to_threshold": reach, "trained": trained,
                         "mean": statistics.mean(flat),
                         "reached": hit, "runs": len(flat), "loop_seconds": statistics.mean(loop),
                         "auc": statistics.mean(auc), "r_precision": statistics.mean(rprec)}
    print(f"\n{'recipe':<12}{'loop s':>8}{'AUC':>9}{'R-prec':>8}{'to ' + str(args.threshold):>9}{'reached':>9}   per checkpoint")
    for name, s in summary.items():
        per = ", ".join(f"{statistics.mean([r if r is not None else n for r, n in zip(rs, s['trained'][c])]):.0f}"
                        for c, rs in s["episodes_to_threshold"].items())
        print(f"{name:<12}{s['loop_seconds']:>8.1f}{s['auc']:>9.5f}{s['r_precision']:>8.3f}{s['mean']:>9.0f}"
              f"{s['reached']:>5}/{s['runs']:<3}   {per}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
