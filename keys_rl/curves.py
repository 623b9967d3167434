"""Training curves: the window that turns updates into curve points, the figure, and the summary printed at the end.

Example:
    >>> curve = CurveWindow(every=4, agents=1)
    >>> point = curve.add(0, episodes=4, batch=4, successes=3, step_sum=6.0, ret=0.5, loss=0.1, entropy=2.0)
    >>> point["success_rate"], point["steps_to_target"]
    (0.75, 2.0)
"""

from __future__ import annotations

import math
from pathlib import Path

from torchrl.record.loggers import get_logger

from keys_rl.errors import ConfigError
from keys_rl.plotting import subplots

__all__ = ["CURVE_KEYS", "CurveWindow", "format_run_summary", "make_logger", "plot_curves"]

#: the quantities of a training curve point (and of the TorchRL logger's scalars)
CURVE_KEYS = ("return", "success_rate", "steps_to_target", "loss", "entropy")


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


def _trained(t: dict) -> str:
    """``"N episodes in S s (R episodes/s)"``, counting only this process's part of a resumed run."""
    resumed = t.get("resumed_at") or 0
    algo = t.get("algo")
    head = f"trained {t['episodes']} episodes" + (f" with {algo}" if algo not in (None, "reinforce") else "")
    if resumed:
        head += f" (resumed at {resumed}: {t['episodes'] - resumed} of them"
        return head + f" in {t['seconds']:.0f} s, {t['episodes_per_second']:.0f} episodes/s)"
    return head + f" in {t['seconds']:.0f} s ({t['episodes_per_second']:.0f} episodes/s)"


def format_run_summary(m: dict) -> str:
    """What ``python -m keys_rl.train`` prints at the end: training speed (and the algorithm, if not REINFORCE)
    and each evaluation set's results beside every evaluated baseline's.

    Example:
        >>> r = {"success_rate": 0.99, "steps_to_target": 1.5}
        >>> print(format_run_summary({"training": {"episodes": 64, "seconds": 1.0, "episodes_per_second": 64.0,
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
