r"""The report's statistics: pooling evaluation summaries over runs, and word-vector similarity of unseen classes.

Each table cell reads ``m ± s (± a)``:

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

Example:
    >>> from keys_rl.report.stats import pool
    >>> pool([(2, 0.5, 0.5), (2, 1.0, 0.0)])  # two runs of two episodes: [0, 1] and [1, 1]
    (0.75, 0.4330127018922193, 4)
"""

from __future__ import annotations

import math
from collections import defaultdict

import torch

from keys_rl.report.runs import Run, config_ontology
from keys_rl.world import class_vectors

__all__ = ["column_summaries", "finite", "pearson", "pool", "pooled_summary", "unseen_class_similarity"]


def finite(x) -> bool:
    """Whether ``x`` is a number that is neither ``None``, NaN nor infinite."""
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def pool(parts) -> tuple[float, float, int]:
    """Pools ``(count, mean, std)`` groups into the mean and population std of all their values.

    Groups with count 0 or a non-finite mean are skipped; a missing std counts as 0.

    Returns:
        ``(mean, std, count)``; ``(nan, nan, 0)`` when nothing is left.
    """
    parts = [(n, m, s if finite(s) else 0.0) for n, m, s in parts if n and finite(m)]
    total = sum(n for n, _, _ in parts)
    if not total:
        return math.nan, math.nan, 0
    mean = sum(n * m for n, m, _ in parts) / total
    var = sum(n * (s * s + (m - mean) ** 2) for n, m, s in parts) / total
    return mean, math.sqrt(max(var, 0.0)), total


def _spread(values) -> float:
    vals = [v for v in values if finite(v)]
    if len(vals) < 2:
        return math.nan
    mu = sum(vals) / len(vals)
    return math.sqrt(sum((v - mu) ** 2 for v in vals) / (len(vals) - 1))


def _successes(s: dict) -> int:
    return round(s["episodes"] * s["success_rate"]) if finite(s.get("success_rate")) else 0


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
    onto = config_ontology(config)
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



def pearson(xs, ys) -> float:
    """Pearson's correlation of the finite pairs of ``xs`` and ``ys`` (NaN: fewer than 3, or no spread)."""
    pairs = [(x, y) for x, y in zip(xs, ys) if finite(x) and finite(y)]
    if len(pairs) < 3:
        return math.nan
    mx = sum(x for x, _ in pairs) / len(pairs)
    my = sum(y for _, y in pairs) / len(pairs)
    sxy = sum((x - mx) * (y - my) for x, y in pairs)
    sxx = sum((x - mx) ** 2 for x, _ in pairs)
    syy = sum((y - my) ** 2 for _, y in pairs)
    return sxy / math.sqrt(sxx * syy) if sxx > 0 and syy > 0 else math.nan
