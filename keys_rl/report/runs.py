"""The runs of a sweep: discovery (:func:`find_runs`), states (:func:`run_status`), the grid (:func:`expected_jobs`).

Run states (:func:`run_status`): ``complete`` (a ``metrics.json`` with every evaluation set
of its config), ``failed`` (a ``failed.json`` written by :func:`keys_rl.cli.run_cli` when the
job raised), ``incomplete`` (started, neither file: still running or killed) and
``missing`` (in the sweep's grid, no run directory). :func:`collect` puts them together in
a :class:`Sweep`, so that nothing is silently dropped.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
from hydra.core.override_parser.overrides_parser import OverridesParser

from keys_rl.cli import FAILED_FILE
from keys_rl.errors import KeysRLError
from keys_rl.world import Ontology

__all__ = ["Run", "Sweep", "collect", "config_ontology", "expected_jobs", "find_runs", "run_status"]

METRICS_FILE = "metrics.json"
CONFIG_FILE = Path(".hydra") / "config.yaml"
OVERRIDES_FILE = Path(".hydra") / "overrides.yaml"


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
        """The run's column: :attr:`base_variant`, with ``/<algo>`` for a run not trained by REINFORCE
        (``algo=ppo|a2c``: ``scratch/ppo``), so the algorithms get columns of their own."""
        algo = (self.config.get("algo") or {}).get("name", "reinforce")
        return self.base_variant if algo == "reinforce" else f"{self.base_variant}/{algo}"

    @property
    def base_variant(self) -> str:
        """``architecture`` (the architecture study; with ``/<variant>`` unless it is scratch),
        else ``variant`` from the config, else inferred (target-blind, pre-trained or scratch)."""
        arch = self.config.get("architecture")
        if arch:
            variant = self.config.get("variant") or "scratch"
            return str(arch) if variant == "scratch" else f"{arch}/{variant}"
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


def config_ontology(config: dict) -> Ontology:
    """The ontology that a run's config (``env.ontology``) names."""
    return Ontology.load((config.get("env") or {}).get("ontology", "paper"))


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
