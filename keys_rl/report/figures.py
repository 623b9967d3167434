"""The report's PNG figures: training curves, success and steps per policy, class-wise bars, similarity.

Box plots need the per-episode steps: :func:`keys_rl.evaluate.summarize` stores their
histogram (``steps_hist``), so the quartiles are exact. Runs written before that field
existed are drawn as mean ± standard deviation, and the figure says so.
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from keys_rl.plotting import subplots
from keys_rl.report.columns import COLORS, ENV_SET_TITLES, policy_color, policy_order, policy_title
from keys_rl.report.runs import Run
from keys_rl.report.stats import finite

__all__ = ["classwise_figure", "curves_figure", "similarity_figure", "success_steps_figure"]


def curves_figure(runs: list[Run], path: Path, title: str) -> Path | None:
    """Training curves (return, success, steps) per variant: mean and 90% band over runs (``None``: no curves)."""
    by_variant: dict[str, list[list[dict]]] = defaultdict(list)
    for r in runs:
        if r.metrics.get("curve"):
            by_variant[r.variant].append(r.metrics["curve"])
    if not by_variant:
        return None
    panels = (("return", "reward (mean discounted return)"), ("success_rate", "success rate"),
              ("steps_to_target", "steps to target (successful episodes)"))
    fig, axes = subplots(1, 3, figsize=(14, 3.8))
    for variant in policy_order(by_variant):
        curves = by_variant[variant]
        grid = np.array([p["episodes"] for p in min(curves, key=len)], dtype=float)
        for ax, (key, label) in zip(axes, panels):
            ys = []
            for c in curves:
                x = np.array([p["episodes"] for p in c], dtype=float)
                y = np.array([np.nan if p.get(key) is None else p[key] for p in c], dtype=float)
                ys.append(np.interp(grid, x, y))
            ys = np.array(ys)
            color = COLORS.get(variant)
            ax.plot(grid, np.nanmean(ys, 0), color=color, lw=1.6, label=f"{policy_title(variant)} ({len(curves)} runs)")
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
    """Box-plot statistics (for ``Axes.bxp``) of a histogram of steps; quartiles interpolated like numpy's."""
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


def success_steps_figure(pooled: dict, env_sets: list[str], path: Path, title: str) -> tuple[Path, bool]:
    """Success bars and steps-to-target box plots per evaluation set; ``(path, exact)``, ``exact`` when every
    box comes from per-episode steps."""
    fig, axes = subplots(2, len(env_sets), figsize=(4.8 * len(env_sets), 7), squeeze=False)
    exact = True
    for j, s in enumerate(env_sets):
        cols = pooled[s]
        policies = policy_order(cols)
        ax = axes[0, j]
        x = range(len(policies))
        ax.bar(x, [cols[p]["success_rate"] for p in policies], color=[policy_color(p) for p in policies],
               yerr=[cols[p]["success_agent_std"] if finite(cols[p]["success_agent_std"]) else 0 for p in policies],
               capsize=3)
        for i, p in enumerate(policies):
            err = cols[p]["success_agent_std"] if finite(cols[p]["success_agent_std"]) else 0.0
            ax.text(i, cols[p]["success_rate"] + err + 0.015, f"{cols[p]['success_rate']:.2f}", ha="center",
                    fontsize=8)
        ax.set_xticks(list(x), [policy_title(p) for p in policies], rotation=30, ha="right", fontsize=8)
        ax.set_ylim(0, 1.12)
        ax.set_title(f"success rate: {ENV_SET_TITLES.get(s, s)}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
        ax = axes[1, j]
        stats, fallback = [], []
        for i, p in enumerate(policies):
            st = _box_stats(cols[p]["steps_hist"]) if cols[p]["steps_hist"] else None
            if st is None:
                fallback.append(i)
                exact = exact and not finite(cols[p]["steps_to_target"])
            else:
                stats.append((i, st))
        if stats:
            bp = ax.bxp([st for _, st in stats], positions=[i for i, _ in stats], showmeans=True, patch_artist=True,
                        widths=0.6, medianprops={"color": "white", "ls": "--", "lw": 1.5},
                        meanprops={"marker": "^", "markerfacecolor": "red", "markeredgecolor": "red"},
                        flierprops={"marker": "o", "markersize": 3})
            for patch, (i, _) in zip(bp["boxes"], stats):
                patch.set_facecolor(policy_color(policies[i]))
        for i in fallback:
            p = policies[i]
            if finite(cols[p]["steps_to_target"]):
                ax.errorbar([i], [cols[p]["steps_to_target"]], yerr=[cols[p]["steps_std"]], fmt="^", color="red",
                            capsize=4)
        ax.set_xticks(list(range(len(policies))), [policy_title(p) for p in policies], rotation=30, ha="right",
                      fontsize=8)
        ax.set_xlim(-0.6, len(policies) - 0.4)
        ax.set_title(f"steps to target: {ENV_SET_TITLES.get(s, s)}", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    note = ("box: quartiles, white dashed: median, red triangle: mean (exact, from per-episode steps)" if exact else
            "box plots where per-episode steps exist; red triangle with bar: mean ± std (runs without steps_hist)")
    fig.suptitle(f"{title}\n{note}; success error bars: std over agents", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path, exact


def classwise_figure(pooled: dict, classes: list[str], labels: list[str], path: Path, title: str) -> Path:
    """Success (top) and steps to target (bottom) per class and policy."""
    policies = policy_order(pooled)
    fig, axes = subplots(2, 1, figsize=(min(max(10.0, 0.13 * len(classes) * len(policies) + 2), 22), 7.5),
                             sharex=True)
    width = 0.8 / len(policies)
    x = np.arange(len(classes))
    for k, p in enumerate(policies):
        pc = pooled[p]["per_class"]
        sr = [(pc.get(c) or {}).get("success_rate", np.nan) for c in classes]
        st = [(pc.get(c) or {}).get("steps_to_target", np.nan) for c in classes]
        off = (k - (len(policies) - 1) / 2) * width
        axes[0].bar(x + off, sr, width, color=policy_color(p), label=policy_title(p))
        axes[1].bar(x + off, [np.nan if v is None else v for v in st], width, color=policy_color(p))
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


def similarity_figure(pooled: dict, sim: dict, path: Path, title: str) -> Path:
    """Success on each unseen class against its cosine similarity to the nearest training class."""
    fig, ax = subplots(figsize=(6.5, 4.5))
    for p in policy_order(pooled):
        if p in ("oracle", "oracle_paper"):
            continue
        pts = [(sim[c]["cosine"], (pooled[p]["per_class"].get(c) or {}).get("success_rate")) for c in sim]
        pts = [(x, y) for x, y in pts if finite(y)]
        if pts:
            ax.scatter([x for x, _ in pts], [y for _, y in pts], color=policy_color(p), label=policy_title(p),
                       s=22)
    best = next((p for p in ("pretrained", "scratch") if p in pooled), None)
    if best:
        for c, s in sim.items():
            y = (pooled[best]["per_class"].get(c) or {}).get("success_rate")
            if finite(y):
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
