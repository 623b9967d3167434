"""Proxy pre-training time of several recipes against the paper's (``conf/proxy/{paper,fast_transfer}.yaml``).

Runs :func:`keys_rl.pretrain.pretrain` for every recipe in one process, interleaved (A, B, B, A,
...), each on ``--fraction`` of its ``proxy.steps``, and prints per recipe the time per step,
the share of it spent drawing minibatches (map generation and labels, timed on their own right
after), the estimated time of the full loop (time per step x ``proxy.steps``; the held-out
batches, their scoring and the checkpoint, the same for every recipe, are reported apart as
"other") and the ratio first recipe / each other one per round and its median. Wall and CPU
time of the loop are both reported (CPU time is less disturbed by other jobs on a shared
machine). With ``--fraction 1`` the runs are the real pre-trainings and their held-out AUC /
R-precision are printed too. A recipe is ``NAME=OVERRIDES`` (space-separated Hydra overrides of
``conf/pretrain.yaml``); the default compares ``paper="proxy=paper"`` with ``fast_transfer="proxy=fast_transfer"``::

    python benchmarks/pretrain_speed.py                              # 3 rounds, 10 % of the steps
    python benchmarks/pretrain_speed.py --fraction 1 --rounds 1      # full runs, with proxy quality
    python benchmarks/pretrain_speed.py --recipe paper=proxy=paper \\
        --recipe merged="proxy=paper proxy.merge_blank_poses=true"   # the paper's protocol, blank poses merged
    python benchmarks/pretrain_speed.py --breakdown 100              # ms per step in each phase instead

``--breakdown N`` times N steps of each recipe (interleaved in blocks of 10) phase by phase:
drawing the minibatch (map generation, labels), the loss forward pass, backward, Adam.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from keys_rl.nn import build_actor
from keys_rl.objectives import ProxyLoss
from keys_rl.pretrain import pretrain, proxy_batch
from keys_rl.compute import Compute
from keys_rl.world import Ontology, WorldConfig

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_RECIPES = {"paper": ["proxy=paper"], "fast_transfer": ["proxy=fast_transfer"]}


def recipe_config(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("pretrain", overrides=overrides)


def draw(p, world, onto, gen):
    """One minibatch of the recipe ``p`` (a ``proxy`` config node), as :func:`pretrain` draws it."""
    return proxy_batch(p.batch_size, world, onto, gen, p.classes, p.queries_per_map, p.merge_blank_poses)


def batch_ms(cfg, steps: int) -> float:
    """Milliseconds per step of drawing the recipe's minibatches alone (same generator kind as pretrain)."""
    world, onto = WorldConfig.from_config(cfg.env.world), Ontology.load(cfg.env.ontology)
    gen = torch.Generator().manual_seed(cfg.seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        draw(cfg.proxy, world, onto, gen)
    return (time.perf_counter() - t0) / steps * 1e3


def run(overrides: list[str], fraction: float, out: Path) -> dict:
    full = recipe_config(overrides)
    steps = max(1, round(full.proxy.steps * fraction))
    cfg = recipe_config([*overrides, f"proxy.steps={steps}", "proxy.progress=false", f"output={out}"])
    wall0 = time.perf_counter()
    m = pretrain(cfg)
    wall = time.perf_counter() - wall0
    loop_ms = m["seconds"] / steps * 1e3
    return {"steps": steps, "full_steps": full.proxy.steps, "loop_ms": loop_ms, "batch_ms": batch_ms(cfg, min(steps, 50)),
            "est_full_s": loop_ms * full.proxy.steps / 1e3, "other_s": wall - m["seconds"],
            "est_full_cpu_s": m["cpu_seconds"] * full.proxy.steps / steps, "auc": m["after"]["auc"],
            "r_precision": m["after"]["r_precision"], "rows": cfg.proxy.batch_size * (cfg.proxy.queries_per_map or 1)}


def breakdown(steps: int, recipes: dict) -> None:
    """Prints ms per step of each phase of :func:`pretrain`'s loop for every recipe."""
    phases = ("minibatch", "forward", "backward", "adam")
    state, total = {}, {r: dict.fromkeys(phases, 0.0) for r in recipes}
    for name, overrides in recipes.items():
        cfg = recipe_config(overrides)
        compute = Compute.from_config(cfg.compute)
        compute.configure_process(cfg)
        onto = Ontology.load(cfg.env.ontology)
        loss_fn = ProxyLoss(build_actor(cfg.model, cfg.vocab, onto, compute))
        state[name] = (cfg.proxy, WorldConfig.from_config(cfg.env.world), onto, torch.Generator().manual_seed(0),
                       loss_fn, torch.optim.Adam(loss_fn.parameters(), lr=cfg.proxy.lr))
    order = list(recipes)
    for block in range(-(-steps // 10)):
        for name in order if block % 2 == 0 else order[::-1]:
            p, world, onto, gen, loss_fn, optim = state[name]
            for _ in range(min(10, steps - 10 * block)):
                t = [time.perf_counter()]
                batch = draw(p, world, onto, gen)
                t.append(time.perf_counter())
                loss = loss_fn(batch)["loss_proxy"]
                t.append(time.perf_counter())
                optim.zero_grad()
                loss.backward()
                t.append(time.perf_counter())
                optim.step()
                t.append(time.perf_counter())
                for phase, a, b in zip(phases, t, t[1:]):
                    total[name][phase] += b - a
    print(f"{'ms per step':<12}" + "".join(f"{ph:>11}" for ph in (*phases, "total")) + f"{'x steps = s':>13}")
    for name in order:
        ms = {k: v / steps * 1e3 for k, v in total[name].items()}
        print(f"{name:<12}" + "".join(f"{ms[ph]:>11.1f}" for ph in phases) + f"{sum(ms.values()):>11.1f}"
              + f"{sum(ms.values()) * state[name][0].steps / 1e3:>13.1f}")


def parse_recipes(specs: list[str]) -> dict:
    if not specs:
        return dict(DEFAULT_RECIPES)
    recipes = {}
    for spec in specs:
        name, sep, overrides = spec.partition("=")
        if not sep or not name:
            raise SystemExit(f"--recipe {spec!r}: expected NAME=OVERRIDES, e.g. paper=proxy=paper")
        recipes[name] = overrides.split()
    if len(recipes) < 2:
        raise SystemExit("--recipe: give at least two recipes (the first is the reference)")
    return recipes


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", action="append", default=[], metavar="NAME=OVERRIDES",
                    help="a recipe to time (repeatable; the first is the reference); default: paper and fast")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--fraction", type=float, default=0.1, help="share of each recipe's proxy.steps per run")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--override", action="append", default=[], metavar="KEY=VALUE",
                    help="Hydra override for every recipe (repeatable)")
    ap.add_argument("--breakdown", type=int, default=0, metavar="STEPS", help="time STEPS steps phase by phase")
    args = ap.parse_args()
    recipes = {name: [*ov, f"compute.threads={args.threads}", *args.override] for name, ov in parse_recipes(args.recipe).items()}
    if args.breakdown:
        return breakdown(args.breakdown, recipes)
    order, results = list(recipes), {r: [] for r in recipes}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.rounds):
            for name in order if k % 2 == 0 else order[::-1]:
                res = run(recipes[name], args.fraction, Path(tmp) / name / "policy.pt")
                results[name].append(res)
                print(f"round {k}: {name:<8} {res['steps']:>5} steps x {res['rows']:>2} rows: {res['loop_ms']:6.1f} ms/step "
                      f"(minibatch {res['batch_ms']:5.1f}), full loop ~{res['est_full_s']:6.1f} s wall / "
                      f"~{res['est_full_cpu_s']:6.1f} s CPU, other {res['other_s']:4.1f} s", flush=True)
    print(f"\n{'recipe':<10}{'steps':>7}{'ms/step':>10}{'minibatch':>11}{'loop s':>9}{'CPU s':>9}{'other s':>9}"
          + ("{:>9}{:>8}".format("AUC", "R-prec") if args.fraction >= 1 else ""))
    for name, rs in results.items():
        med = lambda key: statistics.median(r[key] for r in rs)  # noqa: E731
        line = (f"{name:<10}{rs[0]['full_steps']:>7}{med('loop_ms'):>10.1f}{med('batch_ms'):>11.1f}"
                f"{med('est_full_s'):>9.1f}{med('est_full_cpu_s'):>9.1f}{med('other_s'):>9.1f}")
        if args.fraction >= 1:
            line += f"{med('auc'):>9.4f}{med('r_precision'):>8.3f}"
        print(line)
    ref = order[0]
    for name in order[1:]:
        for key, what in (("est_full_s", "wall"), ("est_full_cpu_s", "CPU")):
            ratios = [a[key] / b[key] for a, b in zip(results[ref], results[name])]
            print(f"{ref} / {name}, {what} time of the loop: median {statistics.median(ratios):.1f}x "
                  f"(per round: {', '.join(f'{r:.1f}' for r in ratios)})")


if __name__ == "__main__":
    main()
