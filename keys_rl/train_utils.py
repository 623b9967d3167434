"""The builders and bookkeeping of :mod:`keys_rl.train`: everything but the training loop itself.

As in TorchRL's ``sota-implementations`` (a ``utils`` module beside each ``main``), the
entry point reads top to bottom as build / loop / finish, and the pieces it builds come
from here: the run directory and the agents' configs, the loss, the learning-rate
schedule, the logger, the log window that turns updates into curve points, the
``skip_existing`` check, the curve figure and the summary printed at the end.

Example:
    >>> curve = CurveWindow(every=4, agents=1)
    >>> point = curve.add(0, episodes=4, batch=4, successes=3, step_sum=6.0, ret=0.5, loss=0.1, entropy=2.0)
    >>> point["success_rate"], point["steps_to_target"]
    (0.75, 2.0)
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf
from torchrl.record.loggers import get_logger

from keys_rl.atomic import atomic_write
from keys_rl.errors import ConfigError, check_int
from keys_rl.jsonio import plain
from keys_rl.nn import reads_history
from keys_rl.objectives import ReinforceLoss
from keys_rl.plotting import subplots

__all__ = ["CURVE_KEYS", "IMPLIED", "CurveWindow", "agent_configs", "build_loss", "config_diff", "finished_metrics",
           "format_summary", "make_logger", "make_schedule", "plot_curves", "run_directory", "write_metrics"]

#: the quantities of a training curve point (and of the TorchRL logger's scalars)
CURVE_KEYS = ("return", "success_rate", "steps_to_target", "loss", "entropy")

#: config fields that do not change a run's results (ignored when deciding to skip or resume it)
VOLATILE = ("threads", "malloc_reuse", "device", "run_dir", "skip_existing", "resume", "train.snapshot_every",
            "env.cache_dir", "train.progress", "eval.progress", "proxy.progress", "log.logger", "log.plot",
            "eval.baseline_cache")


def run_directory(cfg) -> Path:
    """``cfg.run_dir`` if set, else Hydra's output directory (``outputs/train/<date>/<time>`` outside Hydra).

    ``resume=true`` continues the snapshot of the directory it gets here: with Hydra's
    single-run default (a new timestamped directory) there is nothing to continue, so a
    resumed single run needs the killed run's ``run_dir=`` (a multirun's job directories
    are fixed by the sweep, so resuming a sweep needs nothing more).
    """
    if cfg.run_dir:
        return Path(cfg.run_dir)
    hydra = HydraConfig.get() if HydraConfig.initialized() else None
    if cfg.resume and (hydra is None or hydra.mode != RunMode.MULTIRUN):
        raise ConfigError("resume", True, "the directory of the run to continue (a new run directory has no snapshot)",
                          "add run_dir=<the killed run's directory>, e.g. run_dir=outputs/train/<date>/<time> "
                          "resume=true")
    if hydra is not None and hydra.runtime.output_dir:
        return Path(hydra.runtime.output_dir)
    return Path("outputs/train") / time.strftime("%Y-%m-%d/%H-%M-%S")


def agent_configs(cfg, run_dir: Path) -> list[tuple]:
    """``[(config, run_dir)]`` of every agent of a run: itself for ``agents=1``, else one per agent.

    With ``agents=K > 1``, agent ``k`` gets ``seed = agent_seeds[k]`` (default
    ``seed + k``), ``env.id = agent_env_ids[k]`` (default ``env.id``), ``agents=1`` and
    the directory ``<run_dir>/agent<k>_env<id>_seed<seed>``: the config and directory a
    single run of it would have, so its ``metrics.json`` records the same config.
    """
    K = check_int(cfg.agents, "agents", fix="e.g. agents=10 (independent agents trained in one process)")
    if K == 1:
        if cfg.agent_seeds or cfg.agent_env_ids:
            raise ConfigError("agents", 1, "agents > 1 when agent_seeds or agent_env_ids are given",
                              "set agents to their length")
        return [(cfg, run_dir)]
    seeds = list(cfg.agent_seeds or [int(cfg.seed) + k for k in range(K)])
    ids = list(cfg.agent_env_ids or [int(cfg.env.id)] * K)
    for name, values in (("agent_seeds", seeds), ("agent_env_ids", ids)):
        if len(values) != K or any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in values):
            raise ConfigError(name, values, f"a list of {K} non-negative integers (one per agent, agents={K})",
                              f"e.g. {name}=[{','.join(str(i) for i in range(K))}] or {name}=null")
    if len(set(zip(seeds, ids))) < K:
        raise ConfigError("agent_seeds", seeds, "a different (seed, env id) pair for every agent",
                          "agents with the same seed and env id would be identical")
    out = []
    for k, (seed, env_id) in enumerate(zip(seeds, ids)):
        c = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False)) if OmegaConf.is_config(cfg) else \
            OmegaConf.create(dict(cfg))
        sub = run_dir / f"agent{k}_env{env_id}_seed{seed}"
        c.merge_with({"seed": seed, "agents": 1, "agent_seeds": None, "agent_env_ids": None, "run_dir": str(sub),
                      "env": {"id": env_id}})
        out.append((c, sub))
    return out


def _flatten(d, prefix=""):
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        out.update(_flatten(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


#: config fields added after runs were recorded, or removed since (issue #31: options that did not pay), with the
#: value a config without the field computes with: a config that lacks one counts as holding this value (so a
#: finished run of an older version is still skipped or resumed, and one recorded with a removed option's other
#: value, e.g. ``model.history_gate: true``, is told apart by that field)
IMPLIED = {"model.dedup_nodes": False, "loss.normalisers": "masks",
           "model.history_gate": False, "loss.baseline_decay": 0.9, "proxy.lr_final": None,
           "proxy.label_smoothing": 0.0, "proxy.pos_weight": 1.0}


def config_diff(old: dict, new: dict) -> list[str]:
    """Dotted keys whose values differ between two resolved configs, ignoring :data:`VOLATILE`.

    A key of :data:`IMPLIED` that one side lacks (and the other holds) counts as its value there.

    Example:
        >>> config_diff({"seed": 0, "threads": 1, "train": {"lr": 0.1}}, {"seed": 0, "threads": 2, "train": {"lr": 0.2}})
        ['train.lr']
        >>> config_diff({"loss": {"gamma": 0.5}}, {"loss": {"gamma": 0.5, "normalisers": "masks"}})
        []
        >>> config_diff({"model": {"history_gate": True}}, {"model": {}})  # a removed option's other value
        ['model.history_gate']
    """
    a, b = _flatten(old), _flatten(new)
    a, b = ({**{k: v for k, v in IMPLIED.items() if k in other}, **mine} for mine, other in ((a, b), (b, a)))
    return [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)
            and not any(k == v or k.startswith(v + ".") for v in VOLATILE)]


def finished_metrics(cfg, run_dir: Path, resolved: dict) -> dict | None:
    """The run directory's final ``metrics.json`` if it exists and was produced by this config.

    ``None`` (train again) when the file is missing, torn, lacks an ``eval.env_sets``
    entry, or records a config that differs outside :data:`VOLATILE` (printed).
    """
    path = run_dir / "metrics.json"
    if not path.is_file():
        return None
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(old, dict) or any(not isinstance(old.get(s), dict) for s in cfg.eval.env_sets):
        return None
    if isinstance(old.get("config"), dict):
        diff = config_diff(old["config"], resolved)
        if diff:
            print(f"{path} was produced by another config ({', '.join(diff[:6])}{' ...' if len(diff) > 6 else ''}): "
                  "training again", flush=True)
            return None
    return old


def check_history_config(cfg) -> None:
    """A network that reads the history features (``model.history=true``) needs them observed and a per-step forward.

    Raises:
        ConfigError: ``model.history`` without ``env.history``, with ``train.reuse_logits`` (the once-per-episode
            logits cache would be wrong: the logits change every step) or with ``agents > 1``.
    """
    if not cfg.model.get("history", False):
        return
    if not cfg.env.get("history", False):
        raise ConfigError("env.history", cfg.env.get("history"), "true with model.history=true (the network reads "
                          "the env's history features)", "add env.history=true, or +experiment=history")
    if cfg.train.reuse_logits:
        raise ConfigError("train.reuse_logits", cfg.train.reuse_logits,
                          "false with model.history=true: the logits change every step, so they cannot be computed "
                          "once per episode", "add train.reuse_logits=false, or +experiment=history")
    if cfg.agents != 1:
        raise ConfigError("agents", cfg.agents, "1 with model.history=true (a stack runs the logits once per episode)",
                          "agents=1")


def build_loss(loss_cfg, actor, *, groups: int = 1) -> ReinforceLoss:
    """The loss of a ``loss`` config node (``conf/loss/reinforce.yaml``); ``groups``: agents in a stack."""
    if loss_cfg.name != "reinforce":
        raise ConfigError("loss.name", loss_cfg.name, "'reinforce' for keys_rl.train", "loss=reinforce")
    return ReinforceLoss(
        actor,
        gamma=loss_cfg.gamma,
        baseline=loss_cfg.baseline,
        entropy_coeff=loss_cfg.entropy_coeff,
        # GCNPolicyNet's logits depend only on the map and the target, unless it reads the history features
        episode_static=not reads_history(actor),
        groups=groups,
        normalisers=loss_cfg.normalisers,
    )


def make_schedule(tc, optim, updates: int):
    """The learning-rate schedule of ``train.lr_schedule`` (None: constant)."""
    kind = tc.lr_schedule
    if kind in (None, "constant"):
        return None
    if kind != "cosine":
        raise ConfigError("train.lr_schedule", kind, "constant or cosine", "train.lr_schedule=cosine")
    lr_min = float(tc.lr_min)
    if not 0.0 <= lr_min <= float(tc.lr):
        raise ConfigError("train.lr_min", tc.lr_min, f"a learning rate in [0, train.lr={tc.lr}]", "train.lr_min=1e-4")
    return torch.optim.lr_scheduler.CosineAnnealingLR(optim, T_max=max(updates, 1), eta_min=lr_min)


def make_logger(log_cfg, run_dir: Path):
    """The TorchRL logger of ``log.logger`` under ``<run_dir>/curves`` (None for ``none``)."""
    kind = log_cfg.logger
    if kind in (None, "none", ""):
        return None
    if kind not in ("csv", "tensorboard"):
        raise ConfigError("log.logger", kind, "csv, tensorboard or none", "log.logger=csv")
    try:
        return get_logger(kind, logger_name=str(run_dir), experiment_name="curves")
    except ImportError as err:
        raise ConfigError("log.logger", kind, f"an installed logger backend ({err})",
                          "pip install -c constraints.txt 'keys_rl[tensorboard]' or log.logger=csv") from None


class CurveWindow:
    """Per-agent sums over ``every`` training episodes, turned into curve points.

    Args:
        every: episodes per point (``log.every``).
        agents: agents trained together (one window each).
        state: the ``(curves, windows)`` of a resumed run (:meth:`state`).
    """

    def __init__(self, every: int, agents: int, state: tuple | None = None):
        self.every = every
        self.curves, self.windows = state if state is not None else ([[] for _ in range(agents)],
                                                                     [self._fresh() for _ in range(agents)])

    @staticmethod
    def _fresh() -> dict:
        return {k: 0.0 for k in ("n", "success", "steps", "return", "loss", "entropy", "updates")}

    def state(self) -> tuple:
        return self.curves, self.windows

    def add(self, agent: int, *, episodes: int, batch: int, successes: float, step_sum: float, ret: float,
            loss: float, entropy: float, last: bool = False) -> dict | None:
        """Adds one update of ``batch`` episodes; returns the new curve point when the window is full (or ``last``)."""
        w = self.windows[agent]
        w["n"] += batch
        w["success"] += successes
        w["steps"] += step_sum
        w["return"] += ret * batch
        w["loss"] += loss
        w["entropy"] += entropy
        w["updates"] += 1
        if w["n"] < self.every and not last:
            return None
        point = {
            "episodes": episodes,
            "return": w["return"] / w["n"],
            "success_rate": w["success"] / w["n"],
            "steps_to_target": w["steps"] / max(w["success"], 1),
            "loss": w["loss"] / w["updates"],
            "entropy": w["entropy"] / w["updates"],
        }
        self.curves[agent].append(point)
        self.windows[agent] = self._fresh()
        return point


def plot_curves(curve: list[dict], path: Path, title: str = "", references: dict | None = None) -> Path:
    """Saves return, success rate and steps to target vs. episodes as one PNG.

    Args:
        curve: points with ``episodes``, ``return``, ``success_rate``, ``steps_to_target``.
        path: the PNG file.
        title: figure title.
        references: ``{label: metrics}`` drawn as horizontal dashed lines on the success and
            steps panels (e.g. the final evaluation and the oracle on the same episodes).
    """
    x = [p["episodes"] for p in curve]
    fig, axes = subplots(1, 3, figsize=(13, 3.6))
    panels = (("return", "mean discounted return (training)"), ("success_rate", "success rate"),
              ("steps_to_target", "steps to target (successful episodes)"))
    for ax, (key, label) in zip(axes, panels):
        ax.plot(x, [p[key] for p in curve], lw=1.5, label="training episodes")
        for (name, ref), style in zip((references or {}).items(), ("--", ":", "-.")):
            if key in ref and ref[key] is not None and math.isfinite(ref[key]):
                ax.axhline(ref[key], ls=style, lw=1.2, color="k" if style == "--" else "tab:red",
                           label=f"{name}: {ref[key]:.3g}")
        ax.set_xlabel("training episodes")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if key != "return" and references:
            ax.legend(fontsize=8)
    axes[1].set_ylim(0, 1.02)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def write_metrics(run_dir: Path, metrics: dict) -> Path:
    """Writes ``<run_dir>/metrics.json`` atomically (a temporary file and a rename): a reader never sees half of it."""
    text = json.dumps(plain(metrics), indent=2) + "\n"
    return atomic_write(run_dir / "metrics.json", lambda tmp: tmp.write_text(text))


def _trained(t: dict) -> str:
    """``"N episodes in S s (R episodes/s)"``, counting only this process's part of a resumed run."""
    resumed = t.get("resumed_at") or 0
    algo = t.get("algo")
    head = f"trained {t['episodes']} episodes" + (f" with {algo}" if algo not in (None, "reinforce") else "")
    if resumed:
        head += f" (resumed at {resumed}: {t['episodes'] - resumed} of them"
        return head + f" in {t['seconds']:.0f} s, {t['episodes_per_second']:.0f} episodes/s)"
    return head + f" in {t['seconds']:.0f} s ({t['episodes_per_second']:.0f} episodes/s)"


def format_summary(m: dict) -> str:
    """What ``python -m keys_rl.train`` prints at the end: training speed (and the algorithm, if not REINFORCE)
    and each evaluation set's results beside every evaluated baseline's.

    Example:
        >>> r = {"success_rate": 0.99, "steps_to_target": 1.5}
        >>> print(format_summary({"training": {"episodes": 64, "seconds": 1.0, "episodes_per_second": 64.0,
        ...       "algo": "ppo"}, "train": r, "baselines": {"oracle": {"train": r}}, "run_dir": "runs/x"}))
        trained 64 episodes with ppo in 1 s (64 episodes/s)
        train          success 0.990  steps 1.50   oracle 0.990 / 1.50
        run dir: runs/x
    """
    if "agents" in m:
        t = m["agents"][0]["training"]
        head = (f"trained {len(m['agents'])} agents x {t['episodes']} episodes in {t['seconds']:.0f} s "
                f"({t.get('stack_episodes_per_second', t['episodes_per_second']):.0f} episodes/s together)"
                if "stacked_agents" in t else f"{len(m['agents'])} agents, all finished before")
        body = "\n".join(f"{Path(a['run_dir']).name:<26}" + "".join(
            f"  {s} {r['success_rate']:.3f} / {r['steps_to_target']:.2f}" for s, r in a.items()
            if isinstance(r, dict) and "success_rate" in r) for a in m["agents"])
        return f"{head}\n{body}\nrun dir: {m['run_dir']}"
    lines = [_trained(m["training"])]
    for env_set, r in m.items():
        if isinstance(r, dict) and "success_rate" in r:
            extra = "".join(f"   {name} {b[env_set]['success_rate']:.3f} / {b[env_set]['steps_to_target']:.2f}"
                            for name, b in m["baselines"].items() if env_set in b)
            lines.append(f"{env_set:<14} success {r['success_rate']:.3f}  steps {r['steps_to_target']:.2f}{extra}")
    lines.append(f"run dir: {m['run_dir']}")
    return "\n".join(lines)
