"""``report.md`` of a sweep (:func:`write_report`) and the command line, ``python -m keys_rl.report`` (:func:`main`).

Example:
    >>> write_report("outputs/sweeps/paper_small")  # doctest: +SKIP
    PosixPath('outputs/sweeps/paper_small/report.md')
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

from keys_rl.cli import run_cli
from keys_rl.errors import KeysRLError
from keys_rl.report.columns import ENV_SET_TITLES
from keys_rl.report.figures import classwise_figure, curves_figure, similarity_figure, success_steps_figure
from keys_rl.report.runs import Run, Sweep, collect, config_ontology
from keys_rl.report.stats import unseen_class_similarity
from keys_rl.report.tables import (classwise_table, gain_line, results_table, run_inventory, similarity_table,
                                   status_section, target_earns_table)

__all__ = ["main", "write_report"]

_CELLS = ("Cells: `mean ± std over episodes (± std over agents)`. The mean and the first ± pool every "
          "evaluation episode of every agent in the column, as the paper does (its ± is over episodes); "
          "steps to target count successful episodes only. The parenthesised ± is the standard deviation "
          "of the per-agent means across training runs (for a baseline: across its distinct evaluation "
          "sets, one per training environment on `train`). Baselines play exactly the learned agents' "
          "evaluation episodes (same maps, targets and spawns).")


def write_report(sweep_dir, out=None, *, figures: bool = True) -> Path:
    """Writes ``report.md`` (and ``figures/*.png``) for a sweep directory.

    One section per training regime (fixed or fresh layouts): the run inventory, Table 1
    (training vs unseen environments), Table 2 (unseen classes, with their nearest training
    classes), class-wise results and the figures; then the missing, failed and incomplete runs.

    Args:
        sweep_dir: a Hydra multirun directory of ``python -m keys_rl.train -m ...`` (or any
            folder holding run directories), or a :class:`~keys_rl.report.Sweep` from
            :func:`~keys_rl.report.collect`.
        out: output folder (default: ``sweep_dir``).
        figures: also draw the PNG figures.

    Returns:
        The path of ``report.md``.

    Raises:
        KeysRLError: the directory does not exist, holds no runs, or no run is complete.
    """
    sweep = sweep_dir if isinstance(sweep_dir, Sweep) else collect(sweep_dir)
    out = Path(out) if out is not None else sweep.root
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# keys_rl sweep report: `{sweep.root}`", "", _CELLS, ""]
    complete = sweep.complete
    if not complete:
        _refuse_without_complete_runs(sweep, out, lines)
    regimes: dict[str, list[Run]] = defaultdict(list)
    for r in complete:
        regimes[r.regime].append(r)
    for regime, runs in sorted(regimes.items()):
        lines += _regime_section(regime, runs, out, figures)
    lines += ["## Runs: missing, failed, incomplete", "", *status_section(sweep), ""]
    if sweep.extra:
        lines += [f"{len(sweep.extra)} run directories are not grid points of the last `multirun.yaml` (an "
                  "earlier sweep into the same directory); their complete runs are included above: "
                  + ", ".join(f"`{r.name}`" for r in sweep.extra[:20]) + (" ..." if len(sweep.extra) > 20 else ""), ""]
    path = out / "report.md"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def _refuse_without_complete_runs(sweep: Sweep, out: Path, lines: list[str]) -> None:
    """Writes the run list alone into ``report.md`` and raises the error that says so."""
    lines += ["## Runs", "", *status_section(sweep)]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    raise KeysRLError(f"no run under {str(sweep.root)!r} is complete ({len(sweep.runs)} run directories: "
                      f"{sum(r.status == 'failed' for r in sweep.runs)} failed, "
                      f"{sum(r.status == 'incomplete' for r in sweep.runs)} incomplete); the list is in "
                      f"{out / 'report.md'}. Fix: wait for the sweep or re-run it to resume.")


def _regime_section(regime: str, runs: list[Run], out: Path, figures: bool) -> list[str]:
    """The lines of one training regime: inventory, tables, class-wise table and figures."""
    config = runs[0].config
    sets = list(dict.fromkeys(s for r in runs for s in (r.config.get("eval") or {}).get("env_sets") or []))
    sim = unseen_class_similarity(config) if "unseen_classes" in sets else {}
    lines = [f"## Training regime: {regime}", "", run_inventory(runs), ""]
    pooled_all, tables = _result_tables(runs, sets, sim)
    lines += tables
    seen_set = next((s for s in ("unseen_env", "train") if s in pooled_all), None)
    seen_classes = None
    if seen_set:
        seen_classes = _order_classes(pooled_all[seen_set], config, "targets")
        lines += [f"### Class-wise success / steps to target ({ENV_SET_TITLES[seen_set]}, seen classes)", "",
                  classwise_table(pooled_all[seen_set], seen_classes), ""]
    if figures:
        lines += _figures_section(regime, runs, pooled_all, seen_set, seen_classes, sim, out)
    return lines


def _result_tables(runs: list[Run], sets: list[str], sim: dict) -> tuple[dict, list[str]]:
    """``(pooled summaries by evaluation set and policy, lines)`` of Tables 1 and 2."""
    lines, pooled_all = [], {}
    t1_sets = [s for s in ("train", "unseen_env") if s in sets]
    if t1_sets:
        text, pooled = results_table(runs, t1_sets)
        pooled_all.update(pooled)
        lines += ["### Table 1: training environment vs unseen environments", "", text, ""]
    if "unseen_classes" in sets:
        text, pooled = results_table(runs, ["unseen_classes"])
        pooled_all.update(pooled)
        lines += ["### Table 2: unseen environments with unseen target classes", "", text, ""]
        if sim:
            lines += _similarity_section(pooled["unseen_classes"], sim, runs[0].config.get("vocab") or {})
    earns = target_earns_table(pooled_all)
    if earns:
        lines += ["### What the target earns", "", earns, "",
                  "Success / steps differences on the same episodes: a learned policy minus its target-blind "
                  "variant (`variant=target_blind`), beside the exact oracle minus the target-blind oracle "
                  "(`oracle_blind`: it knows the hidden model but searches for the target marginalised over the "
                  "env's target law), the most that knowing the target can earn. `captured`: the learned "
                  "policy's steps saved by the target as a fraction of the oracle's.", ""]
    return pooled_all, lines


def _similarity_section(pooled: dict, sim: dict, vocab: dict) -> list[str]:
    """Each unseen class beside its nearest training class, the correlations, and the target vector's gain."""
    table, notes = similarity_table(pooled, sim)
    lines = [f"#### Unseen classes: nearest training class (cosine of the "
             f"{vocab.get('source', 'bundled')}/{vocab.get('preprocess', 'raw')} word vectors the policy "
             "reads); cells: success rate / steps to target; most similar first", "", table, "",
             "`same furniture`: the unseen class may spawn near exactly the furniture of its nearest "
             "training class (`yes`), else the Jaccard overlap of the two furniture sets. A class "
             "generalises when its vector is near a training class that lives in the same places; "
             "the `− target-blind` columns (success / steps) are what the target's word vector earns "
             "beyond \"go where furniture is rich\".", ""]
    if notes:
        lines += ["Pearson correlation over the unseen classes: " + "; ".join(notes) + ".", ""]
    gain = gain_line(pooled)
    if gain:
        lines += [gain, ""]
    return lines


def _figures_section(regime: str, runs: list[Run], pooled_all: dict, seen_set: str | None,
                     seen_classes: list[str] | None, sim: dict, out: Path) -> list[str]:
    """Draws the regime's figures under ``out/figures`` and returns the lines that show them."""
    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    slug = "fresh" if regime.startswith("fresh") else "fixed"
    figs = []
    p = curves_figure(runs, fig_dir / f"training_curves_{slug}.png", f"training curves, {regime}")
    if p:
        figs.append(("Training curves (reward, success, steps vs episodes; with vs without pre-training)", p))
    if pooled_all:
        order = [s for s in ("train", "unseen_env", "unseen_classes") if s in pooled_all]
        p, exact = success_steps_figure(pooled_all, order, fig_dir / f"success_steps_{slug}.png", regime)
        figs.append(("Success rate and steps to target" + ("" if exact else
                     " (some runs lack per-episode steps: mean ± std drawn for them)"), p))
    if seen_set:
        p = classwise_figure(pooled_all[seen_set], seen_classes, seen_classes, fig_dir / f"classwise_seen_{slug}.png",
                             f"class-wise success (top) and steps to target (bottom), seen classes, "
                             f"{ENV_SET_TITLES[seen_set]}")
        figs.append(("Class-wise, seen classes", p))
    if "unseen_classes" in pooled_all:
        classes = _order_classes(pooled_all["unseen_classes"], runs[0].config, "unseen_targets")
        labels = [f"{c} (≈{sim[c]['nearest']}, {sim[c]['cosine']:.2f})" if c in sim else c for c in classes]
        p = classwise_figure(pooled_all["unseen_classes"], classes, labels, fig_dir / f"classwise_unseen_{slug}.png",
                             "class-wise success (top) and steps to target (bottom), unseen classes "
                             "(label: nearest training class, cosine)")
        figs.append(("Class-wise, unseen classes", p))
        if sim:
            p = similarity_figure(pooled_all["unseen_classes"], sim, fig_dir / f"similarity_{slug}.png",
                                  "unseen classes: word-vector similarity vs success")
            figs.append(("Word-vector similarity vs unseen-class success", p))
    lines = ["### Figures", ""]
    for caption, p in figs:
        rel = p.relative_to(out) if p.is_relative_to(out) else p
        lines += [f"![{caption}]({rel})", f"*{caption}*", ""]
    return lines


def _order_classes(pooled: dict, config: dict, which: str) -> list[str]:
    """Classes present in ``pooled``, in ontology order (``targets`` or ``unseen_targets``)."""
    present = set()
    for p in pooled.values():
        present |= set(p["per_class"])
    try:
        names = list(getattr(config_ontology(config), which))
    except Exception:  # noqa: BLE001 - the ontology file may have moved: fall back to what is there
        names = sorted(present)
    return [c for c in names if c in present]


def main(argv=None) -> int:
    """``python -m keys_rl.report SWEEP_DIR [--out DIR] [--no-figures]``."""
    parser = argparse.ArgumentParser(prog="python -m keys_rl.report",
                                     description="Tables and figures of a keys_rl training sweep.")
    parser.add_argument("sweep_dir", help="the hydra.sweep.dir of `python -m keys_rl.train -m ...`")
    parser.add_argument("--out", default=None, help="output folder (default: the sweep directory)")
    parser.add_argument("--no-figures", action="store_true", help="write report.md only")
    args = parser.parse_args(argv)

    @run_cli
    def body():
        sweep = collect(args.sweep_dir)
        path = write_report(sweep, args.out, figures=not args.no_figures)
        bad = [r for r in sweep.runs if r.status != "complete"]
        print(f"report: {path}  ({len(sweep.complete)} complete runs; {len(bad)} failed/incomplete; "
              f"{len(sweep.missing)} missing)")
        return 0

    return body()
