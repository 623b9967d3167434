"""The k-fold held-out-class study on the household world: writes docs/household.md.

For each fold k of 5 (``household@fold<k>of5``: 4/5 of the objects trained on, the other 1/5 never),
a target-aware and a target-blind policy are trained (``+experiment=household``, one seed) and
evaluated on the fold's held-out objects in the held-out houses (``unseen_classes``: ids
1000..1099), beside ``oracle``, ``oracle_prior``, ``oracle_blind``, ``random`` and the hedged
policy (:class:`keys_rl.nn.hedge.HedgedPolicyNet`, one row per gate of a grid), all on the same
episodes. The hedge's gate is chosen on the *selection* folds (default 0 and 1) by their mean
held-out success and reported on the others only.

Usage::

    python scripts/household_folds.py                       # train what is missing, evaluate, write the page
    python scripts/household_folds.py --folds 0 1           # some folds only (the page needs all of them)
    python scripts/household_folds.py --report-only         # rewrite docs/household.md from the results

Trained runs and per-fold results live under ``--out`` (``outputs/household_folds``); a run whose
``policy.pt`` exists is not trained again, a fold whose ``results/fold<k>.json`` exists is not evaluated again.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hydra import compose, initialize_config_dir  # noqa: E402

from keys_rl.store.checkpoint import load_policy  # noqa: E402
from keys_rl.evaluate import evaluate  # noqa: E402
from keys_rl.nn import make_actor, policy_net  # noqa: E402
from keys_rl.nn.hedge import HedgedPolicyNet, max_similarity  # noqa: E402
from keys_rl.train import train  # noqa: E402
from keys_rl.world import Ontology  # noqa: E402

BASELINES = ("oracle", "oracle_prior", "oracle_blind", "random")
#: the hedge's gates (low, high, top): weight 0 on the aware net at cosine <= low, ``top`` at >= high
GATES = [*[(lo, lo + w, 1.0) for lo in (0.2, 0.3, 0.4, 0.5, 0.6) for w in (0.1, 0.3)],
         *[(lo, lo + 0.3, 0.5) for lo in (0.3, 0.4, 0.5)]]
COLUMNS = ("oracle", "oracle_prior", "aware", "hedge", "mix0.5", "blind", "oracle_blind", "random")
#: the control: both networks' logits mixed half and half for every target (the ensemble, no similarity)
CONTROL = "mix0.5"
CONTROL_GATE = (-3.0, -2.0, 0.5)  # every cosine is above -2: the weight 0.5 on every word


def gate_name(gate: tuple[float, float, float]) -> str:
    lo, hi, top = gate
    return f"hedge{lo:.1f}-{hi:.1f}" + ("" if top == 1.0 else f"x{top}")


def fold_name(k: int, n: int) -> str:
    return f"household@fold{k}of{n}"


def train_config(run_dir: Path, k: int, n: int, args, blind: bool, vocab: str | None = None):
    overrides = [*([f"vocab={vocab}"] if vocab else []), "+experiment=household", f"env.ontology={fold_name(k, n)}", f"seed={args.seed}",
                 f"train.episodes={args.episodes}", "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false",
                 "train.progress=false", f"run_dir={run_dir}", "compute.threads=1"]
    if blind:
        overrides.append("model.target_blind=true")
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=overrides)


def train_fold(out: Path, k: int, n: int, args) -> dict:
    """Trains the fold's aware and blind policies where missing; their checkpoints and training seconds."""
    runs = {}
    for variant in ("aware", "blind"):
        run_dir = out / f"fold{k}" / variant
        if not (run_dir / "policy.pt").is_file():
            start = time.perf_counter()
            train(train_config(run_dir, k, n, args, variant == "blind"))
            (run_dir / "train_seconds.txt").write_text(f"{time.perf_counter() - start:.1f}\n")
        runs[variant] = run_dir / "policy.pt"
    return runs


def compare_vocab(out: Path, k: int, n: int, vocab: str, args) -> dict:
    """The fold's aware policy trained with another vector source (``vocab=...``), on the same episodes; cached."""
    path = out / "results" / f"vocab_{vocab}_fold{k}.json"
    if path.is_file():
        return json.loads(path.read_text())
    run_dir = out / f"vocab_{vocab}" / f"fold{k}"
    if not (run_dir / "policy.pt").is_file():
        train(train_config(run_dir, k, n, args, False, vocab))
    env_cfg = train_config(out / "unused", k, n, args, False).env
    torch.manual_seed(args.eval_seed)
    res = slim(evaluate(str(run_dir / "policy.pt"), env_cfg, env_set="unseen_classes", episodes=args.eval_episodes,
                        seed=args.eval_seed, batch_size=1000, path=False, progress=False))
    path.write_text(json.dumps(res, indent=1))
    return res


def vocab_rows(out: Path, all_results: dict, select: list[int]) -> list[str]:
    """Held-out success of the aware policy per fold and vector source (the bundled table and each compared one)."""
    sources = sorted({p.stem.split("_fold")[0][6:] for p in (out / "results").glob("vocab_*_fold*.json")})
    if not sources:
        return []
    rows = ["| vectors | " + " | ".join(f"fold {k}" for k in sorted(all_results)) + " | selection folds | reported folds |",
            "|---|" + "---|" * (len(all_results) + 2)]
    for source in ["bundled", *sources]:
        res = {k: (r["aware"] if source == "bundled" else
                   json.loads((out / "results" / f"vocab_{source}_fold{k}.json").read_text())
                   if (out / "results" / f"vocab_{source}_fold{k}.json").is_file() else None)
               for k, r in sorted(all_results.items())}
        cells = [f"{r['success_rate']:.3f}" if r else "—" for r in res.values()]
        sel = [r for k, r in res.items() if k in select and r]
        rep = [r for k, r in res.items() if k not in select and r]
        pool = lambda rs: f"{sum(r['success_rate'] * r['episodes'] for r in rs) / sum(r['episodes'] for r in rs):.3f}" if rs else "—"  # noqa: E731
        rows.append(f"| {source} | " + " | ".join(cells) + f" | {pool(sel)} | {pool(rep)} |")
    return ["", "**Vector sources** (the aware policy's held-out success, same episodes):", "", *rows]


def hedged(aware_path: Path, blind_path: Path, onto: Ontology, gate: tuple[float, float, float]):
    aware, blind = policy_net(load_policy(aware_path)), policy_net(load_policy(blind_path))
    return make_actor(HedgedPolicyNet(aware, blind, onto.target_ids("seen"), *gate))


def slim(m: dict) -> dict:
    """The fields of a summary the page reads (no per-env table)."""
    keep = ("success_rate", "steps_to_target", "episodes")
    return {**{f: m[f] for f in keep}, "per_class": {c: {f: v[f] for f in keep} for c, v in m["per_class"].items()}}


def evaluate_fold(out: Path, k: int, n: int, runs: dict, args) -> dict:
    """Every policy of the fold on the same held-out episodes (``unseen_classes``); cached as JSON."""
    path = out / "results" / f"fold{k}.json"
    onto = Ontology.load(fold_name(k, n))
    env_cfg = train_config(out / "unused", k, n, args, False).env
    kw = dict(env_set="unseen_classes", episodes=args.eval_episodes, seed=args.eval_seed, batch_size=1000,
              path=False, progress=False)
    res = json.loads(path.read_text()) if path.is_file() else {}
    wanted = {**{name: name for name in BASELINES}, "aware": str(runs["aware"]), "blind": str(runs["blind"]),
              **{gate_name(g): g for g in GATES}, CONTROL: CONTROL_GATE}
    missing = [name for name in wanted if name not in res]  # rows an earlier version of this script did not have
    for name in missing:
        policy = wanted[name] if isinstance(wanted[name], str) else hedged(runs["aware"], runs["blind"], onto, wanted[name])
        torch.manual_seed(args.eval_seed)  # a learned policy samples its goals from torch's global generator
        res[name] = slim(evaluate(policy, env_cfg, **kw))
    if "similarity" in res:
        if missing:
            path.write_text(json.dumps(res, indent=1))
        return res
    table = policy_net(load_policy(runs["aware"])).class_vectors
    sim = max_similarity(table[onto.target_ids("unseen")], table[onto.target_ids("seen")])
    res["similarity"] = dict(zip(onto.unseen_targets, [round(float(s), 3) for s in sim]))
    res["train_seconds"] = {v: float((out / f"fold{k}" / v / "train_seconds.txt").read_text())
                            for v in ("aware", "blind") if (out / f"fold{k}" / v / "train_seconds.txt").is_file()}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=1))
    return res


# ------------------------------------------------------------------------------------------------ report
def pooled(results: list[dict], policy: str) -> tuple[float, float, int]:
    """Episode-weighted success, steps (over successes) and episodes of ``policy`` over folds."""
    eps = sum(r[policy]["episodes"] for r in results)
    succ = sum(r[policy]["success_rate"] * r[policy]["episodes"] for r in results)
    steps = sum(r[policy]["steps_to_target"] * r[policy]["success_rate"] * r[policy]["episodes"]
                for r in results if r[policy]["success_rate"] > 0)
    return succ / eps, steps / max(succ, 1e-9), eps


def per_class(results: list[dict], policy: str) -> dict:
    return {c: v["success_rate"] for r in results for c, v in r[policy]["per_class"].items()}


def choose_gate(results: list[dict]) -> str:
    """The hedge row with the highest pooled held-out success on ``results`` (the selection folds)."""
    names = [gate_name(g) for g in GATES]
    return max(names, key=lambda name: pooled(results, name)[0])


def summary_rows(results: list[dict], hedge: str) -> list[str]:
    ref = {p: pooled(results, hedge if p == "hedge" else p) for p in COLUMNS}
    blind = per_class(results, "blind")
    gap = ref["oracle"][0] - ref["oracle_blind"][0]
    rows = ["| policy | success | steps | steps ÷ oracle_prior | target earns | classes below blind − 0.05 | worst class − blind |",
            "|---|---|---|---|---|---|---|"]
    for p in COLUMNS:
        s, st, _ = ref[p]
        cls = per_class(results, hedge if p == "hedge" else p)
        diffs = {c: cls[c] - blind[c] for c in blind}
        worst = min(diffs, key=diffs.get)
        earns = f"{(s - ref['blind'][0]) / gap:+.2f}" if gap > 0 and p in ("aware", "hedge", CONTROL) else "—"
        rows.append(f"| {p + (f' ({hedge[5:]})' if p == 'hedge' else '')} | {s:.3f} | {st:.2f} | {st / ref['oracle_prior'][1]:.2f} | "
                    f"{earns} | {sum(d < -0.05 for d in diffs.values())} of {len(diffs)} | {diffs[worst]:+.2f} ({worst}) |")
    return rows


def per_fold_rows(all_results: dict, hedge: str) -> list[str]:
    rows = ["| fold | objects | episodes | " + " | ".join(COLUMNS) + " |", "|---|---|---|" + "---|" * len(COLUMNS)]
    for k, r in sorted(all_results.items()):
        cells = [f"{r[hedge if p == 'hedge' else p]['success_rate']:.3f}" for p in COLUMNS]
        rows.append(f"| {k} | {len(r['similarity'])} | {r['aware']['episodes']} | " + " | ".join(cells) + " |")
    return rows


def class_rows(results: list[dict], hedge: str) -> list[str]:
    names = {p: per_class(results, hedge if p == "hedge" else p) for p in COLUMNS}
    eps = {c: v["episodes"] for r in results for c, v in r["aware"]["per_class"].items()}
    sim = {c: s for r in results for c, s in r["similarity"].items()}
    rows = ["| class | episodes | max cos to training objects | " + " | ".join(COLUMNS) + " | aware − blind |",
            "|---|---|---|" + "---|" * (len(COLUMNS) + 1)]
    for c in sorted(eps, key=lambda c: names["aware"][c] - names["blind"][c]):
        cells = [f"{names[p][c]:.2f}" for p in COLUMNS]
        rows.append(f"| {c} | {eps[c]} | {sim[c]:.2f} | " + " | ".join(cells) + f" | {names['aware'][c] - names['blind'][c]:+.2f} |")
    return rows


BINS = (0.0, 0.45, 0.55, 0.65, 1.01)


def similarity_rows(results: list[dict], hedge: str) -> list[str]:
    """Per bin of the held-out classes' max cosine to the training objects: mean per-class success gaps to blind."""
    sim = {c: s for r in results for c, s in r["similarity"].items()}
    cls = {p: per_class(results, hedge if p == "hedge" else p) for p in ("aware", "hedge", CONTROL, "blind")}
    rows = ["| max cos to training objects | classes | aware − blind | hedge − blind | mix0.5 − blind |", "|---|---|---|---|---|"]
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        group = [c for c in sim if lo <= sim[c] < hi]
        if group:
            gaps = [sum(cls[p][c] - cls["blind"][c] for c in group) / len(group) for p in ("aware", "hedge", CONTROL)]
            rows.append(f"| {lo:.2f}–{min(hi, 1.0):.2f} | {len(group)} | " + " | ".join(f"{g:+.3f}" for g in gaps) + " |")
    return rows


def gate_rows(all_results: dict, select: list[int]) -> list[str]:
    rows = ["| gate: low–high, weight at high | selection folds " + ",".join(map(str, select)) + " | reported folds |",
            "|---|---|---|"]
    sel = [all_results[k] for k in select]
    rep = [r for k, r in all_results.items() if k not in select]
    for gate in GATES:
        name = gate_name(gate)
        lo, hi, top = gate
        rows.append(f"| {lo:.1f}–{hi:.1f}, {top} | {pooled(sel, name)[0]:.3f} | {pooled(rep, name)[0]:.3f} |")
    return rows


def commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    except OSError:
        return "unknown"


BEGIN, END = "<!-- household_folds:begin -->", "<!-- household_folds:end -->"


def generated_block(all_results: dict, select: list[int], args) -> str:
    """The page's generated part: settings, the summary, per-fold, gate and per-class tables."""
    report = [r for k, r in sorted(all_results.items()) if k not in select]
    hedge = choose_gate([all_results[k] for k in select])
    secs = [s for r in all_results.values() for s in r.get("train_seconds", {}).values()]
    reported = ", ".join(str(k) for k in sorted(all_results) if k not in select)
    return "\n".join([
        BEGIN,
        f"Written by `python scripts/household_folds.py` at commit {commit()}: {len(all_results)} folds, one training "
        f"seed ({args.seed}) per policy, {args.episodes} training episodes each ({min(secs, default=0):.0f}–"
        f"{max(secs, default=0):.0f} s wall per training, 1 thread, on the shared 2-core machine), {args.eval_episodes} "
        f"evaluation episodes per fold (`unseen_classes`: the fold's held-out objects in held-out houses, ids "
        f"1000..1099, `eval.seed={args.eval_seed}`), every policy on the same episodes. The hedge's gate "
        f"({hedge[5:]}) was chosen on folds {', '.join(map(str, select))} (highest pooled held-out success of the "
        f"grid) and is reported on folds {reported} only.",
        "", f"**Reported folds ({reported}), pooled over their episodes:**", "", *summary_rows(report, hedge),
        "", f"**Selection folds ({', '.join(map(str, select))}), for reference (the gate was chosen here):**", "",
        *summary_rows([all_results[k] for k in select], hedge),
        "", "**Success per fold:**", "", *per_fold_rows(all_results, hedge),
        "", "**The gate grid** (pooled held-out success):", "", *gate_rows(all_results, select),
        "", f"**By the word's similarity to the training objects**, reported folds ({reported}), mean over classes:", "",
        *similarity_rows(report, hedge),
        "", f"**Per held-out class, reported folds ({reported})**, success, sorted by aware − blind:", "",
        *class_rows(report, hedge), *vocab_rows(args.out, all_results, select), END])


def write_page(all_results: dict, select: list[int], args, doc: Path) -> None:
    """Replaces the generated block of ``doc`` (between :data:`BEGIN` and :data:`END`; appended if absent)."""
    block = generated_block(all_results, select, args)
    text = doc.read_text() if doc.is_file() else "# The household world\n\n"
    if BEGIN in text and END in text:
        text = text[:text.index(BEGIN)] + block + text[text.index(END) + len(END):]
    else:
        text = text.rstrip("\n") + "\n\n" + block + "\n"
    doc.write_text(text)
    print(f"wrote {doc} (hedge gate {choose_gate([all_results[k] for k in select])[5:]}, chosen on folds {select})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "household_folds")
    parser.add_argument("--folds", type=int, nargs="*", default=None, help="folds to run (default all)")
    parser.add_argument("--num-folds", type=int, default=5)
    parser.add_argument("--select", type=int, nargs="*", default=[0, 1], help="folds the hedge's gate is chosen on")
    parser.add_argument("--episodes", type=int, default=50000, help="training episodes per policy")
    parser.add_argument("--eval-episodes", type=int, default=2000)
    parser.add_argument("--eval-seed", type=int, default=100000)
    parser.add_argument("--seed", type=int, default=0, help="training seed (one seed per policy)")
    parser.add_argument("--report-only", action="store_true")
    parser.add_argument("--compare-vocab", default=None, help="also train the aware policy with vocab=NAME per fold")
    parser.add_argument("--doc", type=Path, default=ROOT / "docs" / "household.md")
    args = parser.parse_args()
    torch.set_num_threads(1)
    folds = list(range(args.num_folds)) if args.folds is None else args.folds
    if not args.report_only:
        for k in folds:
            evaluate_fold(args.out, k, args.num_folds, train_fold(args.out, k, args.num_folds, args), args)
            if args.compare_vocab:
                compare_vocab(args.out, k, args.num_folds, args.compare_vocab, args)
            print(f"fold {k} done", flush=True)
    results = {int(p.stem[4:]): json.loads(p.read_text()) for p in sorted((args.out / "results").glob("fold*.json"))}
    if sorted(results) == list(range(args.num_folds)):
        write_page(results, args.select, args, args.doc)
    else:
        print(f"folds with results: {sorted(results)}; the page needs all {args.num_folds}")


if __name__ == "__main__":
    main()
