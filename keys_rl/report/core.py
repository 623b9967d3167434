r"""Aggregate a sweep of training runs into the paper's tables and figures.

``python -m keys_rl.report <sweep dir> [--out DIR]`` walks a Hydra multirun directory (for
example ``outputs/sweeps/paper_small`` of ``python -m keys_rl.train -m +experiment=paper_small``),
reads every run's ``metrics.json`` and ``.hydra/config.yaml``, and writes ``report.md`` with

* **Table 1**: success rate and steps to target on the training environment and on
  unseen environments for random / no pre-training / pre-training / target-blind /
  ``oracle`` / ``oracle_paper``;
* **Table 2**: the same on unseen environments with unseen target classes, and a table of
  every unseen class with its nearest training class (cosine similarity of the word vectors
  the policy reads) next to each policy's success on it;
* class-wise tables, the run inventory, and the list of **missing, failed and incomplete
  runs** (expected grid points from the sweep's ``multirun.yaml`` versus run directories
  found: nothing is silently dropped);

and PNG figures under ``figures/``: training curves (mean and 90% band over runs, one line
per variant), success bars and steps-to-target box plots, class-wise success and steps for
seen and unseen classes, and word-vector similarity versus unseen-class success.

Statistics. Each table cell reads ``m ± s (± a)``:

* ``m`` pools every evaluation episode of every agent of the column (steps: the
  successful episodes), as the paper does (its 200,000 episodes);
* ``s`` is the standard deviation **over those episodes** (the paper's ``±``), computed
  exactly from each run's count, mean and standard deviation:
  :math:`s^2 = \sum_r n_r (s_r^2 + (m_r - m)^2) / \sum_r n_r`;
* ``(± a)`` is the standard deviation **over agents** of the per-agent means (the spread
  between training runs). For a baseline, which has no training runs, it is taken over
  its distinct evaluation sets (one per training environment for ``train``; the unseen
  sets are the same episodes for every agent, so there is a single one).

Baselines are evaluated by every run on exactly that run's evaluation episodes; identical
episode sets (same ids, seed and count) are counted once.

Box plots need the per-episode steps: :func:`keys_rl.evaluate.summarize` stores their
histogram (``steps_hist``), so the quartiles are exact. Runs written before that field
existed are drawn as mean ± standard deviation, and the figure says so.

Run states (:func:`run_status`): ``complete`` (a ``metrics.json`` with every evaluation set
of its config), ``failed`` (a ``failed.json`` written by :func:`keys_rl.cli.run_cli` when the
job raised), ``incomplete`` (started, neither file: still running or killed) and
``missing`` (in the sweep's grid, no run directory).

Example:
    >>> from keys_rl.report.core import pool
    >>> pool([(2, 0.5, 0.5), (2, 1.0, 0.0)])  # two runs of two episodes: [0, 1] and [1, 1]
    (0.75, 0.4330127018922193, 4)
    >>> write_report("outputs/sweeps/paper_small")  # doctest: +SKIP
    PosixPath('outputs/sweeps/paper_small/report.md')
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from keys_rl.cli import FAILED_FILE, run_cli
from keys_rl.errors import KeysRLError
from keys_rl.plotting import subplots

__all__ = [
    "ENV_SET_TITLES", "POLICY_ORDER", "Run", "Sweep", "collect", "expected_jobs", "find_runs", "main", "pool",
    "pooled_summary", "run_status", "unseen_class_similarity", "write_report",
]

METRICS_FILE = "metrics.json"
CONFIG_FILE = Path(".hydra") / "config.yaml"
OVERRIDES_FILE = Path(".hydra") / "overrides.yaml"

#: columns of the tables, in order: baselines and the learned variants (``variant`` config group)
POLICY_ORDER = ("random", "scratch", "pretrained", "target_blind", "oracle", "oracle_paper")
POLICY_TITLES = {
    "random": "random", "scratch": "no pre-training", "pretrained": "pre-training", "target_blind": "target-blind",
    "oracle": "oracle", "oracle_paper": "oracle_paper",
}
BASELINES = ("random", "oracle", "oracle_paper")
ENV_SET_TITLES = {"train": "training environment", "unseen_env": "unseen environments",
                  "unseen_classes": "unseen environments, unseen classes"}
_COLORS = {"random": "#9e9e9e", "scratch": "#1f77b4", "pretrained": "#2ca02c", "target_blind": "#ff7f0e",
           "oracle": "#4d4d4d", "oracle_paper": "#8c564b"}


# ---------------------------------------------------------------------------- runs
@dataclass
class Run:
    """One run directory of a sweep.

    Attributes:
        path: the run directory.
        name: its path relative to the sweep directory.
        status: ``complete``, ``failed`` or ``incomplete``.
        config: the run's ``.hydra/config.yaml`` (plain dict).
        overrides: the run's ``.hydra/overrides.yaml`` (its grid point).
        metrics: ``metrics.json`` (complete runs only).
        reason: why a run is not complete (error message, missing file).
    """

    path: Path
    name: str
    status: str
    config: dict
    overrides: list[str]
    metrics: dict | None = None
    reason: str = ""

    @property
    def variant(self) -> str:
        """``variant`` from the config, else inferred (target-blind, pre-trained or scratch)."""
        if self.config.get("variant"):
            return str(self.config["variant"])
        if (self.config.get("model") or {}).get("target_blind"):
            return "target_blind"
        return "pretrained" if self.config.get("pretrained") else "scratch"

    @property
    def fresh_layouts(self) -> bool:
        return bool((self.config.get("env") or {}).get("fresh_layouts", False))

    @property
    def regime(self) -> str:
        return "fresh layouts" if self.fresh_layouts else "fixed layout (paper)"

    @property
    def env_id(self):
        return (self.config.get("env") or {}).get("id")

    @property
    def seed(self):
        return self.config.get("seed")


@dataclass
class Sweep:
    """Everything :func:`write_report` needs: the runs found and the grid points without a run.

    Attributes:
        root: the sweep directory.
        runs: every run directory found (any status).
        missing: expected grid points (override lists) without a run directory.
        expected: number of grid points in ``multirun.yaml`` (``None``: no ``multirun.yaml``).
        extra: runs whose overrides are not a grid point of ``multirun.yaml``.
    """

    root: Path
    runs: list[Run]
    missing: list[list[str]] = field(default_factory=list)
    expected: int | None = None
    extra: list[Run] = field(default_factory=list)

    @property
    def complete(self) -> list[Run]:
        return [r for r in self.runs if r.status == "complete"]


def _read_yaml(path: Path):
    with open(path) as f:
        return yaml.safe_load(f)


def run_status(run_dir) -> tuple[str, dict | None, str]:
    """The state of one run directory: ``(status, metrics or None, reason)``.

    ``complete`` needs a readable ``metrics.json`` holding every ``eval.env_sets`` entry
    of the run's config; otherwise ``failed`` if ``failed.json`` exists, else ``incomplete``.
    """
    run_dir = Path(run_dir)
    reason = ""
    path = run_dir / METRICS_FILE
    if path.is_file():
        try:
            metrics = json.loads(path.read_text())
            try:
                sets = list(((_read_yaml(run_dir / CONFIG_FILE) or {}).get("eval") or {}).get("env_sets") or [])
            except (OSError, yaml.YAMLError):
                sets = []
            lacking = [s for s in sets if not isinstance(metrics.get(s), dict)]
            if not lacking:
                return "complete", metrics, ""
            reason = f"metrics.json lacks the evaluation sets {lacking}"
        except (OSError, json.JSONDecodeError) as err:
            reason = f"metrics.json is unreadable ({err})"
    failed = run_dir / FAILED_FILE
    if failed.is_file():
        try:
            info = json.loads(failed.read_text())
            msg = f"{info.get('error_type', 'error')}: {info.get('message', '')}"
        except (OSError, json.JSONDecodeError):
            msg = "failed.json is unreadable"
        return "failed", None, msg
    return "incomplete", None, reason or "no metrics.json (still running, or killed: re-run the sweep to resume)"


def find_runs(sweep_dir) -> list[Run]:
    """Every run directory (a folder with ``.hydra/config.yaml``) under ``sweep_dir``, sorted by path."""
    root = Path(sweep_dir)
    runs = []
    for cfg_path in sorted(root.rglob(str(CONFIG_FILE))):
        run_dir = cfg_path.parent.parent
        if ".submitit" in run_dir.parts:
            continue
        try:
            config = _read_yaml(cfg_path) or {}
        except yaml.YAMLError as err:
            runs.append(Run(run_dir, _rel(run_dir, root), "incomplete", {}, [], reason=f"bad config.yaml ({err})"))
            continue
        if isinstance(config, dict) and int(config.get("agents") or 1) > 1:
            continue  # a stack of agents (agents=K): its agents' own directories are the runs
        overrides = []
        if (run_dir / OVERRIDES_FILE).is_file():
            overrides = [str(o) for o in (_read_yaml(run_dir / OVERRIDES_FILE) or [])]
        status, metrics, reason = run_status(run_dir)
        runs.append(Run(run_dir, _rel(run_dir, root), status, config, overrides, metrics, reason))
    return runs


def _rel(path: Path, root: Path) -> str:
    rel = str(path.relative_to(root)) if path != root else "."
    return rel


def expected_jobs(sweep_dir) -> list[list[str]] | None:
    """The grid points of the sweep's ``multirun.yaml``, as Hydra's basic sweeper expands them.

    Combines ``hydra.sweeper.params`` with the command-line overrides
    (``hydra.overrides.task``) exactly like :class:`hydra._internal.core_plugins.basic_sweeper.BasicSweeper`.

    Returns:
        One list of override strings per job (job number = index), or ``None`` when the
        directory has no ``multirun.yaml``.
    """
    path = Path(sweep_dir) / "multirun.yaml"
    if not path.is_file():
        return None
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    hydra_cfg = (_read_yaml(path) or {}).get("hydra") or {}
    params = (hydra_cfg.get("sweeper") or {}).get("params") or {}
    args = [f"{k}={v}" for k, v in params.items()]
    args += list((hydra_cfg.get("overrides") or {}).get("task") or [])
    overrides = OverridesParser.create().parse_overrides(args)
    return [list(job) for batch in BasicSweeper.split_arguments(overrides, None) for job in batch]


def _override_key(overrides) -> frozenset:
    return frozenset(str(o).strip() for o in overrides)


def collect(sweep_dir) -> Sweep:
    """Finds the runs of ``sweep_dir`` and matches them against its grid.

    Raises:
        KeysRLError: the directory does not exist or holds no run directory.
    """
    root = Path(sweep_dir).expanduser()
    if not root.is_dir():
        raise KeysRLError(f"sweep directory {str(root)!r} does not exist. Fix: pass the hydra.sweep.dir of a "
                          "`python -m keys_rl.train -m ...` sweep, e.g. outputs/sweeps/paper_small.")
    runs = find_runs(root)
    if not runs:
        raise KeysRLError(
            f"sweep directory {str(root)!r} holds no training runs (no */.hydra/config.yaml below it). Fix: pass the "
            "directory a multirun wrote (e.g. outputs/sweeps/paper_small after `python -m keys_rl.train -m "
            "+experiment=paper_small hydra/launcher=joblib`), or wait until its first job has started."
        )
    jobs = expected_jobs(root)
    sweep = Sweep(root, runs, expected=None if jobs is None else len(jobs))
    if jobs is not None:
        found = {_override_key(r.overrides) for r in runs}
        sweep.missing = [j for j in jobs if _override_key(j) not in found]
        grid = {_override_key(j) for j in jobs}
        sweep.extra = [r for r in runs if _override_key(r.overrides) not in grid]
    return sweep


# ---------------------------------------------------------------------------- statistics
def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def pool(parts) -> tuple[float, float, int]:
    """Pools ``(count, mean, std)`` groups into the mean and population std of all their values.

    Groups with count 0 or a non-finite mean are skipped; a missing std counts as 0.

    Returns:
        ``(mean, std, count)``; ``(nan, nan, 0)`` when nothing is left.
    """
    parts = [(n, m, s if _finite(s) else 0.0) for n, m, s in parts if n and _finite(m)]
    total = sum(n for n, _, _ in parts)
    if not total:
        return math.nan, math.nan, 0
    mean = sum(n * m for n, m, _ in parts) / total
    var = sum(n * (s * s + (m - mean) ** 2) for n, m, s in parts) / total
    return mean, math.sqrt(max(var, 0.0)), total


def _spread(values) -> float:
    vals = [v for v in values if _finite(v)]
    if len(vals) < 2:
        return math.nan
    mu = sum(vals) / len(vals)
    return math.sqrt(sum((v - mu) ** 2 for v in vals) / (len(vals) - 1))


def _successes(s: dict) -> int:
    return round(s["episodes"] * s["success_rate"]) if _finite(s.get("success_rate")) else 0


def pooled_summary(summaries: list[dict]) -> dict:
    """Pools :func:`keys_rl.evaluate.summarize` dicts (one per agent or evaluation set).

    Returns:
        ``episodes``, ``success_rate``, ``success_std`` (over episodes),
        ``success_agent_std`` (over the summaries' means), ``steps_to_target``,
        ``steps_std``, ``steps_agent_std``, ``n`` (summaries pooled), ``steps_hist``
        (summed; ``None`` if any summary lacks it) and ``per_class`` (each class pooled
        the same way).
    """
    out: dict = {"n": len(summaries)}
    if not summaries:
        return {**out, "episodes": 0, "success_rate": math.nan, "success_std": math.nan,
                "success_agent_std": math.nan, "steps_to_target": math.nan, "steps_std": math.nan,
                "steps_agent_std": math.nan, "steps_hist": None, "per_class": {}}
    out["success_rate"], out["success_std"], out["episodes"] = pool(
        (s["episodes"], s.get("success_rate"), s.get("success_std")) for s in summaries)
    out["steps_to_target"], out["steps_std"], out["successes"] = pool(
        (_successes(s), s.get("steps_to_target"), s.get("steps_std")) for s in summaries)
    out["success_agent_std"] = _spread(s.get("success_rate") for s in summaries)
    out["steps_agent_std"] = _spread(s.get("steps_to_target") for s in summaries)
    hists = [s.get("steps_hist") for s in summaries]
    if all(isinstance(h, list) for h in hists):
        width = max((len(h) for h in hists), default=0)
        out["steps_hist"] = [sum(h[k] for h in hists if k < len(h)) for k in range(width)]
    else:
        out["steps_hist"] = None
    classes: dict[str, list[dict]] = defaultdict(list)
    for s in summaries:
        for name, c in (s.get("per_class") or {}).items():
            classes[name].append(c)
    out["per_class"] = {name: _pool_class(cs) for name, cs in classes.items()}
    return out


def _pool_class(cs: list[dict]) -> dict:
    sr, sstd, n = pool((c["episodes"], c.get("success_rate"), c.get("success_std")) for c in cs)
    st, ststd, k = pool((_successes(c), c.get("steps_to_target"), c.get("steps_std")) for c in cs)
    return {"episodes": n, "success_rate": sr, "success_std": sstd, "steps_to_target": st, "steps_std": ststd,
            "successes": k}


def _baseline_key(s: dict) -> tuple:
    return (s.get("env_set"), tuple(s.get("env_ids") or ()), s.get("seed"), s.get("episodes"),
            s.get("fresh_layouts"), s.get("budget"))


def column_summaries(runs: list[Run], env_set: str) -> dict[str, list[dict]]:
    """``{policy: [summary, ...]}`` for one evaluation set: learned variants per agent, baselines per
    distinct evaluation episode set."""
    cols: dict[str, list[dict]] = defaultdict(list)
    seen: dict[str, set] = defaultdict(set)
    for run in runs:
        m = run.metrics or {}
        if isinstance(m.get(env_set), dict):
            cols[run.variant].append(m[env_set])
        for name, per_set in (m.get("baselines") or {}).items():
            s = (per_set or {}).get(env_set)
            if isinstance(s, dict) and _baseline_key(s) not in seen[name]:
                seen[name].add(_baseline_key(s))
                cols[name].append(s)
    return cols


def _order(names) -> list[str]:
    known = [p for p in POLICY_ORDER if p in names]
    return known + sorted(n for n in names if n not in POLICY_ORDER)


def _title(policy: str) -> str:
    return POLICY_TITLES.get(policy, policy)


# ---------------------------------------------------------------------------- word vectors
def unseen_class_similarity(config: dict) -> dict[str, dict]:
    """For each unseen target class: its nearest training target class by word-vector cosine.

    Uses the run's ``vocab`` config and ontology, on the class table the policy reads
    (:func:`keys_rl.world.class_vectors`, preprocessing included; for ``preprocess=raw``
    this is ``load_vectors(vocab).nearest(name, k=1, among=training targets)``).

    Returns:
        ``{class: {"nearest": name, "cosine": float, "furniture_overlap": float,
        "same_places": bool}}``; ``furniture_overlap`` is the Jaccard overlap of the two
        classes' allowed furniture in the ontology (do they appear in similar places?).
    """
    import torch

    from keys_rl.world import Ontology
    from keys_rl.world import class_vectors

    onto = Ontology.load((config.get("env") or {}).get("ontology", "paper"))
    targets, unseen = list(onto.targets), list(onto.unseen_targets)
    if not unseen:
        return {}
    table = class_vectors([*targets, *unseen], config.get("vocab"))
    t, u = table[: len(targets)], table[len(targets):]
    cos = torch.nn.functional.cosine_similarity(u[:, None], t[None], dim=-1)
    out = {}
    for i, name in enumerate(unseen):
        j = int(cos[i].argmax())
        a, b = set(onto.unseen_targets[name]), set(onto.targets[targets[j]])
        out[name] = {"nearest": targets[j], "cosine": float(cos[i, j]),
                     "furniture_overlap": len(a & b) / max(len(a | b), 1), "same_places": a == b}
    return out


# ---------------------------------------------------------------------------- markdown
def _fmt(mean, std, agent_std, digits=2) -> str:
    if not _finite(mean):
        return "—"
    text = f"{mean:.{digits}f} ± {std:.{digits}f}" if _finite(std) else f"{mean:.{digits}f}"
    if _finite(agent_std):
        text += f" (± {agent_std:.{digits}f})"
    return text


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def _results_table(runs: list[Run], env_sets: list[str]) -> tuple[str, dict]:
    pooled = {s: {p: pooled_summary(v) for p, v in column_summaries(runs, s).items()} for s in env_sets}
    policies = _order({p for s in env_sets for p in pooled[s]})
    header = ["evaluation set", "metric", *(_title(p) for p in policies)]
    rows = []
    for s in env_sets:
        cols = pooled[s]
        rows.append([f"**{ENV_SET_TITLES.get(s, s)}**", "success rate",
                     *(_fmt(cols[p]["success_rate"], cols[p]["success_std"], cols[p]["success_agent_std"])
                       if p in cols else "—" for p in policies)])
        rows.append(["", "steps to target",
                     *(_fmt(cols[p]["steps_to_target"], cols[p]["steps_std"], cols[p]["steps_agent_std"])
                       if p in cols else "—" for p in policies)])
        rows.append(["", "agents / episodes",
                     *(f"{cols[p]['n']} / {cols[p]['episodes']}" if p in cols else "—" for p in policies)])
    return _table(header, rows), pooled


def _classwise_table(pooled: dict, classes: list[str]) -> str:
    policies = _order(pooled)
    header = ["class", *(_title(p) for p in policies)]
    rows = []
    for c in classes:
        cells = []
        for p in policies:
            pc = pooled[p]["per_class"].get(c)
            cells.append("—" if pc is None else
                         f"{pc['success_rate']:.2f} / {pc['steps_to_target']:.2f}" if _finite(pc["steps_to_target"])
                         else f"{pc['success_rate']:.2f} / —")
        rows.append([c, *cells])
    return _table(header, rows)


def _pearson(xs, ys) -> float:
    pairs = [(x, y) for x, y in zip(xs, ys) if _finite(x) and _finite(y)]
    if len(pairs) < 3:
        return math.nan
    mx = sum(x for x, _ in pairs) / len(pairs)
    my = sum(y for _, y in pairs) / len(pairs)
    sxy = sum((x - mx) * (y - my) for x, y in pairs)
    sxx = sum((x - mx) ** 2 for x, _ in pairs)
    syy = sum((y - my) ** 2 for _, y in pairs)
    return sxy / math.sqrt(sxx * syy) if sxx > 0 and syy > 0 else math.nan


def _sr_steps(pc: dict | None) -> tuple[float, float]:
    pc = pc or {}
    sr, st = pc.get("success_rate"), pc.get("steps_to_target")
    return (sr if _finite(sr) else math.nan), (st if _finite(st) else math.nan)


def _pair(a: float, b: float, signed: bool = False) -> str:
    f = "{:+.2f}" if signed else "{:.2f}"
    return f"{f.format(a) if _finite(a) else '—'} / {f.format(b) if _finite(b) else '—'}"


def _similarity_table(pooled: dict, sim: dict) -> tuple[str, list[str]]:
    policies = _order(pooled)
    learned = [p for p in policies if p not in BASELINES and p != "target_blind"]
    blind = "target_blind" in pooled
    header = ["unseen class", "nearest training class", "cosine", "same furniture",
              *(_title(p) for p in policies), *(f"{_title(p)} − target-blind" for p in learned if blind)]
    rows, notes = [], []
    order = sorted(sim, key=lambda c: -sim[c]["cosine"])
    for c in order:
        s = sim[c]
        cell = {p: _sr_steps(pooled[p]["per_class"].get(c)) for p in policies}
        same = "yes" if s["same_places"] else f"{s['furniture_overlap']:.2f}"
        gains = [_pair(cell[p][0] - cell["target_blind"][0], cell[p][1] - cell["target_blind"][1], signed=True)
                 for p in learned if blind]
        rows.append([c, s["nearest"], f"{s['cosine']:.2f}", same, *(_pair(*cell[p]) for p in policies), *gains])
    for p in [*learned, *(["target_blind"] if blind else [])]:
        cos = [sim[c]["cosine"] for c in order]
        vals = [_sr_steps(pooled[p]["per_class"].get(c)) for c in order]
        r_sr, r_st = _pearson(cos, [v[0] for v in vals]), _pearson(cos, [v[1] for v in vals])
        if _finite(r_sr):
            notes.append(f"{_title(p)}: r(cosine, success) = {r_sr:.2f}, r(cosine, steps) = {r_st:.2f}")
    return _table(header, rows), notes


def _gain_line(pooled: dict) -> str | None:
    """Learned minus target-blind over all unseen-class episodes (success, steps)."""
    if "target_blind" not in pooled:
        return None
    b = pooled["target_blind"]
    parts = [f"{_title(p)} {p_['success_rate'] - b['success_rate']:+.2f} success, "
             f"{p_['steps_to_target'] - b['steps_to_target']:+.2f} steps"
             for p, p_ in ((p, pooled[p]) for p in _order(pooled) if p not in BASELINES and p != "target_blind")]
    return ("What the target's word vector earns on unseen classes (learned minus target-blind, all episodes): "
            + "; ".join(parts) + ".") if parts else None


def _status_section(sweep: Sweep) -> list[str]:
    lines = []
    bad = [r for r in sweep.runs if r.status != "complete"]
    total = "unknown (no multirun.yaml)" if sweep.expected is None else str(sweep.expected)
    lines.append(f"Grid points expected: {total}; run directories found: {len(sweep.runs)}; complete: "
                 f"{len(sweep.complete)}; failed: {sum(r.status == 'failed' for r in sweep.runs)}; incomplete: "
                 f"{sum(r.status == 'incomplete' for r in sweep.runs)}; missing: {len(sweep.missing)}.")
    if not bad and not sweep.missing:
        lines.append("\nEvery grid point has a complete run.")
        return lines
    rows = [[r.name, r.status, " ".join(r.overrides) or "—", r.reason.replace("|", "\\|")] for r in bad]
    rows += [["—", "missing", " ".join(j), "no run directory (not started; re-run the sweep command)"]
             for j in sweep.missing]
    lines += ["", _table(["run", "status", "overrides", "reason"], rows), "",
              "Re-running the same sweep command skips the complete runs (`skip_existing=true`) and runs the "
              "others again. Only complete runs enter the tables and figures."]
    return lines


def _run_inventory(runs: list[Run]) -> str:
    groups: dict[tuple, list[Run]] = defaultdict(list)
    for r in runs:
        groups[(r.regime, r.variant)].append(r)
    rows = []
    for (regime, variant), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], _order([kv[0][1]]))):
        eps = sorted({(r.metrics.get("training") or {}).get("episodes") for r in rs} - {None})
        secs = [(r.metrics.get("training") or {}).get("seconds") for r in rs]
        secs = [s for s in secs if _finite(s)]
        ev = sorted({((r.config.get("eval") or {}).get("episodes")) for r in rs} - {None})
        rows.append([regime, _title(variant), len(rs), ", ".join(map(str, sorted({r.env_id for r in rs}))),
                     ", ".join(map(str, sorted({r.seed for r in rs}))), ", ".join(map(str, eps)),
                     ", ".join(map(str, ev)), f"{sum(secs) / len(secs):.0f}" if secs else "—"])
    return _table(["training regime", "variant", "agents", "env ids", "seeds", "training episodes",
                   "eval episodes per set", "mean training s"], rows)


# ---------------------------------------------------------------------------- figures
def _curves_figure(runs: list[Run], path: Path, title: str) -> Path | None:
    import numpy as np

    by_variant: dict[str, list[list[dict]]] = defaultdict(list)
    for r in runs:
        if r.metrics.get("curve"):
            by_variant[r.variant].append(r.metrics["curve"])
    if not by_variant:
        return None
    panels = (("return", "reward (mean discounted return)"), ("success_rate", "success rate"),
              ("steps_to_target", "steps to target (successful episodes)"))
    fig, axes = subplots(1, 3, figsize=(14, 3.8))
    for variant in _order(by_variant):
        curves = by_variant[variant]
        grid = np.array([p["episodes"] for p in min(curves, key=len)], dtype=float)
        for ax, (key, label) in zip(axes, panels):
            ys = []
            for c in curves:
                x = np.array([p["episodes"] for p in c], dtype=float)
                y = np.array([np.nan if p.get(key) is None else p[key] for p in c], dtype=float)
                ys.append(np.interp(grid, x, y))
            ys = np.array(ys)
            color = _COLORS.get(variant)
            ax.plot(grid, np.nanmean(ys, 0), color=color, lw=1.6, label=f"{_title(variant)} ({len(curves)} runs)")
            if len(curves) > 1:
                ax.fill_between(grid, np.nanpercentile(ys, 5, 0), np.nanpercentile(ys, 95, 0), color=color,
                                alpha=0.2, lw=0)
            ax.set_title(label, fontsize=10)
            ax.set_xlabel("training episodes")
            ax.grid(alpha=0.3)
    axes[1].set_ylim(0, 1.02)
    axes[1].legend(fontsize=8, loc="lower right")
    fig.suptitle(f"{title}: mean over runs, shaded 5th-95th percentile (90% band)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _box_stats(hist: list[int]) -> dict | None:
    total = sum(hist)
    if not total:
        return None
    cum, acc = [], 0
    for h in hist:
        acc += h
        cum.append(acc)

    def quantile(q):
        # linear interpolation between order statistics, like numpy's default
        pos = q * (total - 1)
        lo, hi = math.floor(pos), math.ceil(pos)
        vlo = next(k for k, c in enumerate(cum) if c > lo)
        vhi = next(k for k, c in enumerate(cum) if c > hi)
        return vlo + (vhi - vlo) * (pos - lo)

    q1, med, q3 = quantile(0.25), quantile(0.5), quantile(0.75)
    mean = sum(k * h for k, h in enumerate(hist)) / total
    values = [k for k, h in enumerate(hist) if h]
    iqr = q3 - q1
    lo_lim, hi_lim = q1 - 1.5 * iqr, q3 + 1.5 * iqr
    inside = [v for v in values if lo_lim <= v <= hi_lim]
    return {"med": med, "q1": q1, "q3": q3, "mean": mean, "whislo": min(inside), "whishi": max(inside),
            "fliers": [v for v in values if v < lo_lim or v > hi_lim]}


def _success_steps_figure(pooled: dict, env_sets: list[str], path: Path, title: str) -> tuple[Path, bool]:
    fig, axes = subplots(2, len(env_sets), figsize=(4.8 * len(env_sets), 7), squeeze=False)
    exact = True
    for j, s in enumerate(env_sets):
        cols = pooled[s]
        policies = _order(cols)
        ax = axes[0, j]
        x = range(len(policies))
        ax.bar(x, [cols[p]["success_rate"] for p in policies], color=[_COLORS.get(p, "#17becf") for p in policies],
               yerr=[cols[p]["success_agent_std"] if _finite(cols[p]["success_agent_std"]) else 0 for p in policies],
               capsize=3)
        for i, p in enumerate(policies):
            err = cols[p]["success_agent_std"] if _finite(cols[p]["success_agent_std"]) else 0.0
            ax.text(i, cols[p]["success_rate"] + err + 0.015, f"{cols[p]['success_rate']:.2f}", ha="center",
                    fontsize=8)
        ax.set_xticks(list(x), [_title(p) for p in policies], rotation=30, ha="right", fontsize=8)
        ax.set_ylim(0, 1.12)
        ax.set_title(f"success rate: {ENV_SET_TITLES.get(s, s)}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax = axes[1, j]
        stats, fallback = [], []
        for i, p in enumerate(policies):
            st = _box_stats(cols[p]["steps_hist"]) if cols[p]["steps_hist"] else None
            if st is None:
                fallback.append(i)
                exact = exact and not _finite(cols[p]["steps_to_target"])
            else:
                stats.append((i, st))
        if stats:
            bp = ax.bxp([st for _, st in stats], positions=[i for i, _ in stats], showmeans=True, patch_artist=True,
                        widths=0.6, medianprops={"color": "white", "ls": "--", "lw": 1.5},
                        meanprops={"marker": "^", "markerfacecolor": "red", "markeredgecolor": "red"},
                        flierprops={"marker": "o", "markersize": 3})
            for patch, (i, _) in zip(bp["boxes"], stats):
                patch.set_facecolor(_COLORS.get(policies[i], "#17becf"))
        for i in fallback:
            p = policies[i]
            if _finite(cols[p]["steps_to_target"]):
                ax.errorbar([i], [cols[p]["steps_to_target"]], yerr=[cols[p]["steps_std"]], fmt="^", color="red",
                            capsize=4)
        ax.set_xticks(list(range(len(policies))), [_title(p) for p in policies], rotation=30, ha="right", fontsize=8)
        ax.set_xlim(-0.6, len(policies) - 0.4)
        ax.set_title(f"steps to target: {ENV_SET_TITLES.get(s, s)}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    note = ("box: quartiles, white dashed: median, red triangle: mean (exact, from per-episode steps)" if exact else
            "box plots where per-episode steps exist; red triangle with bar: mean ± std (runs without steps_hist)")
    fig.suptitle(f"{title}\n{note}; success error bars: std over agents", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path, exact


def _classwise_figure(pooled: dict, classes: list[str], labels: list[str], path: Path, title: str) -> Path:
    import numpy as np

    policies = _order(pooled)
    fig, axes = subplots(2, 1, figsize=(min(max(10.0, 0.13 * len(classes) * len(policies) + 2), 22), 7.5),
                             sharex=True)
    width = 0.8 / len(policies)
    x = np.arange(len(classes))
    for k, p in enumerate(policies):
        pc = pooled[p]["per_class"]
        sr = [(pc.get(c) or {}).get("success_rate", np.nan) for c in classes]
        st = [(pc.get(c) or {}).get("steps_to_target", np.nan) for c in classes]
        off = (k - (len(policies) - 1) / 2) * width
        axes[0].bar(x + off, sr, width, color=_COLORS.get(p, "#17becf"), label=_title(p))
        axes[1].bar(x + off, [np.nan if v is None else v for v in st], width, color=_COLORS.get(p, "#17becf"))
    axes[0].set_ylabel("success rate")
    axes[0].set_ylim(0, 1.05)
    axes[1].set_ylabel("steps to target")
    axes[0].legend(fontsize=8, ncol=len(policies), loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    axes[1].set_xticks(x, labels, rotation=45, ha="right", rotation_mode="anchor", fontsize=8)
    for ax in axes:
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle(title, fontsize=10, y=0.995)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _similarity_figure(pooled: dict, sim: dict, path: Path, title: str) -> Path:
    fig, ax = subplots(figsize=(6.5, 4.5))
    for p in _order(pooled):
        if p in ("oracle", "oracle_paper"):
            continue
        pts = [(sim[c]["cosine"], (pooled[p]["per_class"].get(c) or {}).get("success_rate")) for c in sim]
        pts = [(x, y) for x, y in pts if _finite(y)]
        if pts:
            ax.scatter([x for x, _ in pts], [y for _, y in pts], color=_COLORS.get(p, "#17becf"), label=_title(p),
                       s=22)
    best = next((p for p in ("pretrained", "scratch") if p in pooled), None)
    if best:
        for c, s in sim.items():
            y = (pooled[best]["per_class"].get(c) or {}).get("success_rate")
            if _finite(y):
                ax.annotate(c, (s["cosine"], y), fontsize=7, xytext=(3, 2), textcoords="offset points")
    ax.set_xlabel("cosine similarity to the nearest training class")
    ax.set_ylabel("success rate on the unseen class")
    ax.set_ylim(0, 1.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


# ---------------------------------------------------------------------------- the report
def _slug(regime: str) -> str:
    return "fresh" if regime.startswith("fresh") else "fixed"


def write_report(sweep_dir, out=None, *, figures: bool = True) -> Path:
    """Writes ``report.md`` (and ``figures/*.png``) for a sweep directory.

    Args:
        sweep_dir: a Hydra multirun directory of ``python -m keys_rl.train -m ...`` (or any
            folder holding run directories), or a :class:`Sweep` from :func:`collect`.
        out: output folder (default: ``sweep_dir``).
        figures: also draw the PNG figures.

    Returns:
        The path of ``report.md``.

    Raises:
        KeysRLError: the directory does not exist, holds no runs, or no run is complete.
    """
    sweep = sweep_dir if isinstance(sweep_dir, Sweep) else collect(sweep_dir)
    out = Path(out) if out is not None else sweep.root
    fig_dir = out / "figures"
    out.mkdir(parents=True, exist_ok=True)
    lines = [f"# keys_rl sweep report: `{sweep.root}`", ""]
    lines += ["Cells: `mean ± std over episodes (± std over agents)`. The mean and the first ± pool every "
              "evaluation episode of every agent in the column, as the paper does (its ± is over episodes); "
              "steps to target count successful episodes only. The parenthesised ± is the standard deviation "
              "of the per-agent means across training runs (for a baseline: across its distinct evaluation "
              "sets, one per training environment on `train`). Baselines play exactly the learned agents' "
              "evaluation episodes (same maps, targets and spawns).", ""]
    complete = sweep.complete
    if not complete:
        lines += ["## Runs", "", *_status_section(sweep)]
        (out / "report.md").write_text("\n".join(lines) + "\n")
        raise KeysRLError(f"no run under {str(sweep.root)!r} is complete ({len(sweep.runs)} run directories: "
                          f"{sum(r.status == 'failed' for r in sweep.runs)} failed, "
                          f"{sum(r.status == 'incomplete' for r in sweep.runs)} incomplete); the list is in "
                          f"{out / 'report.md'}. Fix: wait for the sweep or re-run it to resume.")
    regimes: dict[str, list[Run]] = defaultdict(list)
    for r in complete:
        regimes[r.regime].append(r)
    for regime, runs in sorted(regimes.items()):
        slug = _slug(regime)
        sets = list(dict.fromkeys(s for r in runs for s in (r.config.get("eval") or {}).get("env_sets") or []))
        lines += [f"## Training regime: {regime}", "", _run_inventory(runs), ""]
        t1_sets = [s for s in ("train", "unseen_env") if s in sets]
        pooled_all = {}
        if t1_sets:
            text, pooled = _results_table(runs, t1_sets)
            pooled_all.update(pooled)
            lines += ["### Table 1: training environment vs unseen environments", "", text, ""]
        if "unseen_classes" in sets:
            text, pooled = _results_table(runs, ["unseen_classes"])
            pooled_all.update(pooled)
            lines += ["### Table 2: unseen environments with unseen target classes", "", text, ""]
            sim = unseen_class_similarity(runs[0].config)
            if sim:
                table, notes = _similarity_table(pooled["unseen_classes"], sim)
                vocab = runs[0].config.get("vocab") or {}
                lines += [f"#### Unseen classes: nearest training class (cosine of the "
                          f"{vocab.get('source', 'bundled')}/{vocab.get('preprocess', 'raw')} word vectors the policy "
                          "reads); cells: success rate / steps to target; most similar first", "", table, "",
                          "`same furniture`: the unseen class may spawn near exactly the furniture of its nearest "
                          "training class (`yes`), else the Jaccard overlap of the two furniture sets. A class "
                          "generalises when its vector is near a training class that lives in the same places; "
                          "the `− target-blind` columns (success / steps) are what the target's word vector earns "
                          "beyond \"go where furniture is rich\".", ""]
                if notes:
                    lines += ["Pearson correlation over the unseen classes: " + "; ".join(notes) + ".", ""]
                gain = _gain_line(pooled["unseen_classes"])
                if gain:
                    lines += [gain, ""]
        seen_set = next((s for s in ("unseen_env", "train") if s in pooled_all), None)
        if seen_set:
            classes = _order_classes(pooled_all[seen_set], runs[0].config, "targets")
            lines += [f"### Class-wise success / steps to target ({ENV_SET_TITLES[seen_set]}, seen classes)", "",
                      _classwise_table(pooled_all[seen_set], classes), ""]
        if figures:
            fig_dir.mkdir(parents=True, exist_ok=True)
            figs = []
            title = f"{regime}"
            p = _curves_figure(runs, fig_dir / f"training_curves_{slug}.png", f"training curves, {title}")
            if p:
                figs.append(("Training curves (reward, success, steps vs episodes; with vs without pre-training)", p))
            if pooled_all:
                order = [s for s in ("train", "unseen_env", "unseen_classes") if s in pooled_all]
                p, exact = _success_steps_figure(pooled_all, order, fig_dir / f"success_steps_{slug}.png", title)
                figs.append(("Success rate and steps to target" + ("" if exact else
                             " (some runs lack per-episode steps: mean ± std drawn for them)"), p))
            if seen_set:
                classes = _order_classes(pooled_all[seen_set], runs[0].config, "targets")
                p = _classwise_figure(pooled_all[seen_set], classes, classes, fig_dir / f"classwise_seen_{slug}.png",
                                      f"class-wise success (top) and steps to target (bottom), seen classes, "
                                      f"{ENV_SET_TITLES[seen_set]}")
                figs.append(("Class-wise, seen classes", p))
            if "unseen_classes" in pooled_all:
                sim = unseen_class_similarity(runs[0].config)
                classes = _order_classes(pooled_all["unseen_classes"], runs[0].config, "unseen_targets")
                labels = [f"{c} (≈{sim[c]['nearest']}, {sim[c]['cosine']:.2f})" if c in sim else c for c in classes]
                p = _classwise_figure(pooled_all["unseen_classes"], classes, labels,
                                      fig_dir / f"classwise_unseen_{slug}.png",
                                      "class-wise success (top) and steps to target (bottom), unseen classes "
                                      "(label: nearest training class, cosine)")
                figs.append(("Class-wise, unseen classes", p))
                if sim:
                    p = _similarity_figure(pooled_all["unseen_classes"], sim, fig_dir / f"similarity_{slug}.png",
                                           "unseen classes: word-vector similarity vs success")
                    figs.append(("Word-vector similarity vs unseen-class success", p))
            lines += ["### Figures", ""]
            for caption, p in figs:
                rel = p.relative_to(out) if p.is_relative_to(out) else p
                lines += [f"![{caption}]({rel})", f"*{caption}*", ""]
    lines += ["## Runs: missing, failed, incomplete", "", *_status_section(sweep), ""]
    if sweep.extra:
        lines += [f"{len(sweep.extra)} run directories are not grid points of the last `multirun.yaml` (an "
                  "earlier sweep into the same directory); their complete runs are included above: "
                  + ", ".join(f"`{r.name}`" for r in sweep.extra[:20]) + (" ..." if len(sweep.extra) > 20 else ""), ""]
    path = out / "report.md"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def _order_classes(pooled: dict, config: dict, which: str) -> list[str]:
    """Classes present in ``pooled``, in ontology order (``targets`` or ``unseen_targets``)."""
    present = set()
    for p in pooled.values():
        present |= set(p["per_class"])
    try:
        from keys_rl.world import Ontology

        onto = Ontology.load((config.get("env") or {}).get("ontology", "paper"))
        names = list(getattr(onto, which))
    except Exception:  # noqa: BLE001 - the ontology file may have moved: fall back to what is there
        names = sorted(present)
    return [c for c in names if c in present]


# ---------------------------------------------------------------------------- CLI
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


if __name__ == "__main__":
    sys.exit(main())
