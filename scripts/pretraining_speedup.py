"""Measures the proxy pre-training speed-up (paper Fig. 3): seeds x {without, with} pre-training.

    python scripts/pretraining_speedup.py --seeds 5 --episodes 20000 --out outputs/pretraining_speedup

Trains every agent with ``keys_rl.train.train`` on environment ``--env-id`` (the default
config, ``+experiment=pretrained`` for the pre-trained variant, which pre-trains once into
``<out>/pretrained``), then prints per variant the episodes needed to first reach a
smoothed success rate of ``--threshold`` (moving mean over 3 curve points), the training
time that took (episodes / the run's training speed), the proxy pre-training's own time and
the final evaluation, and writes ``<out>/pretraining_speedup.png`` (mean and 5-95 % band over seeds)
and ``<out>/summary.json``. Runs that already have a ``metrics.json`` are reused, whatever
their settings: use a new ``--out`` when you change a setting.

``--pretrained-override`` adds Hydra overrides to the pre-trained variant only (after
``+experiment=pretrained``; repeatable), e.g. ``--pretrained-override train.lr=1e-3
--pretrained-override proxy.steps=3000``; ``--variants`` restricts the run to some variants.
The checkpoint in ``<out>/pretrained`` is reused as it is, so proxy overrides need a new ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

CONF = Path(__file__).resolve().parent.parent / "conf"
VARIANTS = (("scratch", "no pre-training", "tab:blue"), ("pretrained", "with pre-training", "tab:orange"))


def run(variant: str, seed: int, args) -> dict:
    from hydra import compose, initialize_config_dir

    from keys_rl.train import train

    run_dir = args.out / f"{variant}_s{seed}"
    if (run_dir / "metrics.json").is_file():
        return json.loads((run_dir / "metrics.json").read_text())
    ov = [f"train.episodes={args.episodes}", "log.every=500", f"compute.threads={args.threads}", "train.progress=false",
          "log.logger=none", f"seed={seed}", f"env.id={args.env_id}", f"run_dir={run_dir}",
          f"+pretrained_dir={args.out / 'pretrained'}"]
    if variant == "pretrained":
        ov += ["+experiment=pretrained", *args.pretrained_override]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=ov)
    return train(cfg)


def first_reach(curve, threshold: float, smooth: int = 3):
    s = np.array([p["success_rate"] for p in curve])
    x = np.array([p["episodes"] for p in curve])
    sm = np.convolve(s, np.ones(smooth) / smooth, mode="valid")
    hit = np.nonzero(sm >= threshold)[0]
    return int(x[smooth - 1:][hit[0]]) if len(hit) else None


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=20000)
    ap.add_argument("--env-id", type=int, default=0)
    ap.add_argument("--threshold", type=float, default=0.9)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("outputs/pretraining_speedup"))
    ap.add_argument("--pretrained-override", action="append", default=[], metavar="KEY=VALUE",
                    help="Hydra override for the pre-trained variant only (repeatable)")
    ap.add_argument("--variants", nargs="+", choices=[v for v, _, _ in VARIANTS], default=[v for v, _, _ in VARIANTS])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from keys_rl.plotting import subplots

    fig, axes = subplots(1, 3, figsize=(14, 3.8))
    summary = {}
    for variant, label, color in VARIANTS:
        if variant not in args.variants:
            continue
        ms = [run(variant, s, args) for s in range(args.seeds)]
        x = np.array([p["episodes"] for p in ms[0]["curve"]])
        for ax, key, title in zip(axes, ("return", "success_rate", "steps_to_target"),
                                  ("return (discounted)", "success rate", "steps to target")):
            y = np.array([[p[key] for p in m["curve"]] for m in ms])
            ax.plot(x, y.mean(0), color=color, label=f"{label} (mean of {len(ms)})")
            ax.fill_between(x, np.percentile(y, 5, 0), np.percentile(y, 95, 0), color=color, alpha=0.25)
            ax.set_title(title)
            ax.set_xlabel("training episodes")
            ax.grid(alpha=0.3)
        reach = [first_reach(m["curve"], args.threshold) for m in ms]
        mean = lambda s, k: float(np.mean([m[s][k] for m in ms]))  # noqa: E731
        secs = [None if r is None else r / m["training"]["episodes_per_second"] for r, m in zip(reach, ms)]
        summary[variant] = {
            "episodes_to_threshold": reach,
            "seconds_to_threshold": secs,
            "training_seconds": [m["training"]["seconds"] for m in ms],
            "train": {"success_rate": mean("train", "success_rate"), "steps_to_target": mean("train", "steps_to_target")},
            "unseen_env": {"success_rate": mean("unseen_env", "success_rate"),
                           "steps_to_target": mean("unseen_env", "steps_to_target")},
        }
        reached = [x for x in secs if x is not None]
        print(f"{label:<18} episodes to {args.threshold:.2f} success: {reach} "
              f"(training time {np.mean(reached) if reached else float('nan'):.1f} s, mean of those that reached it)   "
              f"train {summary[variant]['train']}   unseen_env {summary[variant]['unseen_env']}")
    for f in sorted((args.out / "pretrained").glob("*/pretrain_metrics.json")):
        pm = json.loads(f.read_text())
        summary.setdefault("proxy_pretraining", {})[f.parent.name] = {
            "steps": pm["steps"], "seconds": pm["seconds"], "after": pm["after"]}
        print(f"proxy pre-training {f.parent.name}: {pm['steps']} steps in {pm['seconds']:.0f} s, held-out AUC "
              f"{pm['after']['auc']:.4f}, R-precision {pm['after']['r_precision']:.3f}, precision "
              f"{pm['after']['precision']:.3f} / recall {pm['after']['recall']:.3f}")
    summary["pretrained_overrides"] = args.pretrained_override
    axes[1].axhline(args.threshold, ls=":", color="k", lw=1)
    axes[1].set_ylim(0, 1.02)
    axes[1].legend(fontsize=8)
    extra = f"; pre-trained variant: {' '.join(args.pretrained_override)}" if args.pretrained_override else ""
    fig.suptitle(f"env {args.env_id}, {args.episodes:,} episodes per agent, {args.seeds} seeds; "
                 f"band: 5th-95th percentile over seeds{extra}", fontsize=10)
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "pretraining_speedup.png", dpi=110)
    (args.out / "summary.json").write_text(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()
