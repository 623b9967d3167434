"""Training throughput of the policy architectures: ``model=pyg`` layers against the paper's ``model=gcn`` fast path.

Run by hand (not part of the tests):

    python benchmarks/architectures.py                       # every conf/architecture + pyg_gcn1, 3 repeats, 1 thread
    python benchmarks/architectures.py --archs pyg_gcn1 gat --repeats 5
    python benchmarks/architectures.py --json out.json

Every repeat trains the reference (``model=gcn``, the default config) and then each
architecture for ``--train-episodes`` episodes with :func:`keys_rl.train.train` (no final
evaluation), in turn: ref, a, b, ..., ref, a, b, ...; so a slow drift of a shared machine hits
all alike. Printed per architecture: the median episodes/s, the median of the per-repeat
ratios to the reference (the figure the issue's ``>= 0.3x`` bound is about for ``pyg_gcn1``)
and the number of trained parameters. ``pyg_gcn1`` is ``model=pyg model.conv=GCNConv
model.layers=1``: the paper's network through PyG's ``GCNConv`` (the same logits as the
reference, ``tests/test_pyg.py``); the other names are the files of ``conf/architecture``
(the study of ``+experiment=architectures``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from throughput import bench_train, compose, interleaved  # noqa: E402  (benchmarks/ is not a package)

EXTRA = {"pyg_gcn1": ["model=pyg", "model.conv=GCNConv", "model.layers=1"]}


def overrides_of(name: str) -> list[str]:
    """The config overrides of an architecture name: ``pyg_gcn1`` or a ``conf/architecture`` file."""
    return EXTRA[name] if name in EXTRA else [f"+architecture={name}"]


def parameters_of(overrides: list[str]) -> int:
    from keys_rl.nn import build_actor
    from keys_rl.world import Ontology

    cfg = compose(overrides)
    return sum(p.numel() for p in build_actor(cfg.model, cfg.vocab, Ontology.load(cfg.env.ontology)).parameters())


def main():
    names = ["pyg_gcn1", *sorted(p.stem for p in (ROOT / "conf" / "architecture").glob("*.yaml"))]
    ap = argparse.ArgumentParser(description="keys_rl architecture throughput")
    ap.add_argument("--archs", nargs="+", default=names, help=f"any of {names}")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--train-episodes", type=int, default=3200)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    fns = {"gcn": lambda: bench_train(args.train_episodes, args.threads)}
    for name in args.archs:
        fns[name] = (lambda o: lambda: bench_train(args.train_episodes, args.threads, overrides=o))(overrides_of(name))
    runs = interleaved(fns, args.repeats)
    res = {"threads": args.threads, "episodes": args.train_episodes, "repeats": args.repeats, "rows": {}}
    print(f"{'architecture':<14}{'episodes/s':>12}{'x gcn':>8}{'parameters':>12}  per-repeat ratios")
    for name in fns:
        ratios = runs.get(f"{name}_over_gcn_per_repeat", [1.0])
        row = {"episodes_per_s": runs[name]["episodes_per_s"], "ratio_to_gcn": statistics.median(ratios),
               "ratios": ratios, "parameters": parameters_of([] if name == "gcn" else overrides_of(name))}
        res["rows"][name] = row
        print(f"{name:<14}{row['episodes_per_s']:>12.0f}{row['ratio_to_gcn']:>8.2f}{row['parameters']:>12}  "
              + " ".join(f"{r:.2f}" for r in ratios))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
