"""The report's markdown tables: results per evaluation set, class-wise, unseen-class similarity, run lists.

Example:
    >>> from keys_rl.report.tables import markdown_table
    >>> print(markdown_table(["policy", "success"], [["random", "0.30"]]))
    | policy | success |
    |---|---|
    | random | 0.30 |
"""

from __future__ import annotations

import math
from collections import defaultdict

from keys_rl.store.checkpoint import load_policy
from keys_rl.errors import KeysRLError
from keys_rl.report.columns import ENV_SET_TITLES, RATIO_BASELINES, learned_policies, policy_order, policy_title
from keys_rl.report.runs import Run, Sweep
from keys_rl.report.stats import column_summaries, finite, pearson, pooled_summary

__all__ = ["classwise_table", "gain_line", "markdown_table", "results_table", "run_inventory", "similarity_table",
           "status_section", "target_earns_table"]


def _fmt(mean, std, agent_std, digits=2) -> str:
    if not finite(mean):
        return "—"
    text = f"{mean:.{digits}f} ± {std:.{digits}f}" if finite(std) else f"{mean:.{digits}f}"
    if finite(agent_std):
        text += f" (± {agent_std:.{digits}f})"
    return text


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    """A markdown table: the header row, the separator, one line per row."""
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def results_table(runs: list[Run], env_sets: list[str]) -> tuple[str, dict]:
    """``(table, pooled)``: success and steps per policy on each evaluation set, and the pooled summaries
    ``{env_set: {policy: pooled_summary}}`` behind it."""
    pooled = {s: {p: pooled_summary(v) for p, v in column_summaries(runs, s).items()} for s in env_sets}
    policies = policy_order({p for s in env_sets for p in pooled[s]})
    header = ["evaluation set", "metric", *(policy_title(p) for p in policies)]
    rows = []
    for s in env_sets:
        cols = pooled[s]
        rows.append([f"**{ENV_SET_TITLES.get(s, s)}**", "success rate",
                     *(_fmt(cols[p]["success_rate"], cols[p]["success_std"], cols[p]["success_agent_std"])
                       if p in cols else "—" for p in policies)])
        rows.append(["", "steps to target",
                     *(_fmt(cols[p]["steps_to_target"], cols[p]["steps_std"], cols[p]["steps_agent_std"])
                       if p in cols else "—" for p in policies)])
        for b in (b for b in RATIO_BASELINES if b in cols):  # the same episodes: a paired ratio of the means
            rows.append(["", f"steps ÷ {policy_title(b)}", *(_ratio(cols[p]["steps_to_target"], cols[b]["steps_to_target"])
                                                              if p in cols and p != b else "—" for p in policies)])
        rows.append(["", "agents / episodes",
                     *(f"{cols[p]['n']} / {cols[p]['episodes']}" if p in cols else "—" for p in policies)])
    return markdown_table(header, rows), pooled


def _ratio(a, b) -> str:
    return f"{a / b:.2f}" if finite(a) and finite(b) and b > 0 else "—"


def target_earns_table(pooled_all: dict) -> str | None:
    """What knowing the target earns, per evaluation set: each learned policy minus the target-blind variant,
    beside the exact oracle minus the target-blind oracle, and the fraction of the oracle's steps gain the
    policy captures. ``pooled_all``: ``{env_set: {policy: pooled_summary}}``; None without either blind column.

    Example:
        >>> cols = {"scratch": {"success_rate": 0.9, "steps_to_target": 2.0},
        ...         "target_blind": {"success_rate": 0.8, "steps_to_target": 2.5},
        ...         "oracle": {"success_rate": 1.0, "steps_to_target": 1.4},
        ...         "oracle_blind": {"success_rate": 0.95, "steps_to_target": 2.4}}
        >>> print(target_earns_table({"train": cols}).splitlines()[2])
        | **training environment** | +0.10 / −0.50 | +0.05 / −1.00 | 0.50 |
    """
    sets = [s for s, cols in pooled_all.items() if "target_blind" in cols or "oracle_blind" in cols]
    if not sets:
        return None
    learned = policy_order({p for s in sets for p in learned_policies(pooled_all[s])
                            if "target_blind" in pooled_all[s]})
    header = ["evaluation set", *(f"{policy_title(p)} − target-blind (success / steps)" for p in learned),
              "oracle − target-blind oracle (success / steps)", *(f"{policy_title(p)}: captured" for p in learned)]

    def gap(cols, a, b):
        if a not in cols or b not in cols:
            return math.nan, math.nan
        return (cols[a]["success_rate"] - cols[b]["success_rate"], cols[a]["steps_to_target"]
                - cols[b]["steps_to_target"])

    rows = []
    for s in sets:
        cols = pooled_all[s]
        gaps = [gap(cols, p, "target_blind") for p in learned]
        ref = gap(cols, "oracle", "oracle_blind")
        rows.append([f"**{ENV_SET_TITLES.get(s, s)}**", *(_pair(*g, signed=True).replace("-", "−") for g in gaps),
                     _pair(*ref, signed=True).replace("-", "−"),
                     *(_ratio(-g[1], -ref[1]) if finite(ref[1]) and ref[1] < 0 else "—" for g in gaps)])
    return markdown_table(header, rows)


def classwise_table(pooled: dict, classes: list[str]) -> str:
    """Success rate / steps to target per class (rows) and policy (columns)."""
    policies = policy_order(pooled)
    header = ["class", *(policy_title(p) for p in policies)]
    rows = []
    for c in classes:
        cells = []
        for p in policies:
            pc = pooled[p]["per_class"].get(c)
            cells.append("—" if pc is None else
                         f"{pc['success_rate']:.2f} / {pc['steps_to_target']:.2f}" if finite(pc["steps_to_target"])
                         else f"{pc['success_rate']:.2f} / —")
        rows.append([c, *cells])
    return markdown_table(header, rows)



def _sr_steps(pc: dict | None) -> tuple[float, float]:
    pc = pc or {}
    sr, st = pc.get("success_rate"), pc.get("steps_to_target")
    return (sr if finite(sr) else math.nan), (st if finite(st) else math.nan)


def _pair(a: float, b: float, signed: bool = False) -> str:
    f = "{:+.2f}" if signed else "{:.2f}"
    return f"{f.format(a) if finite(a) else '—'} / {f.format(b) if finite(b) else '—'}"


def similarity_table(pooled: dict, sim: dict) -> tuple[str, list[str]]:
    """``(table, notes)``: each unseen class beside its nearest training class and each policy's results on
    it, most similar first; ``notes``: per learned policy, the correlation of cosine and results."""
    policies = policy_order(pooled)
    learned = learned_policies(policies)
    blind = "target_blind" in pooled
    header = ["unseen class", "nearest training class", "cosine", "same furniture",
              *(policy_title(p) for p in policies), *(f"{policy_title(p)} − target-blind" for p in learned if blind)]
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
        r_sr, r_st = pearson(cos, [v[0] for v in vals]), pearson(cos, [v[1] for v in vals])
        if finite(r_sr):
            notes.append(f"{policy_title(p)}: r(cosine, success) = {r_sr:.2f}, r(cosine, steps) = {r_st:.2f}")
    return markdown_table(header, rows), notes


def gain_line(pooled: dict) -> str | None:
    """Learned minus target-blind over all unseen-class episodes (success, steps)."""
    if "target_blind" not in pooled:
        return None
    b = pooled["target_blind"]
    parts = [f"{policy_title(p)} {p_['success_rate'] - b['success_rate']:+.2f} success, "
             f"{p_['steps_to_target'] - b['steps_to_target']:+.2f} steps"
             for p, p_ in ((p, pooled[p]) for p in learned_policies(policy_order(pooled)))]
    return ("What the target's word vector earns on unseen classes (learned minus target-blind, all episodes): "
            + "; ".join(parts) + ".") if parts else None


def status_section(sweep: Sweep) -> list[str]:
    """The lines that count the runs by state and list every run that is not complete."""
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
    lines += ["", markdown_table(["run", "status", "overrides", "reason"], rows), "",
              "Re-running the same sweep command skips the complete runs (`skip_existing=true`) and runs the "
              "others again. Only complete runs enter the tables and figures."]
    return lines


def run_inventory(runs: list[Run]) -> str:
    """One row per (training regime, variant): agents, env ids, seeds, episodes, mean training time and speed,
    the network's trained parameters (from the first run's checkpoint)."""
    groups: dict[tuple, list[Run]] = defaultdict(list)
    for r in runs:
        groups[(r.regime, r.variant)].append(r)
    rows, order = [], policy_order({v for _, v in groups})
    for (regime, variant), rs in sorted(groups.items(), key=lambda kv: (kv[0][0], order.index(kv[0][1]))):
        eps = sorted({(r.metrics.get("training") or {}).get("episodes") for r in rs} - {None})
        secs = [s for s in ((r.metrics.get("training") or {}).get("seconds") for r in rs) if finite(s)]
        speed = [s for s in ((r.metrics.get("training") or {}).get("episodes_per_second") for r in rs) if finite(s)]
        ev = sorted({((r.config.get("eval") or {}).get("episodes")) for r in rs} - {None})
        params = _parameters(rs[0])
        rows.append([regime, policy_title(variant), len(rs), ", ".join(map(str, sorted({r.env_id for r in rs}))),
                     ", ".join(map(str, sorted({r.seed for r in rs}))), ", ".join(map(str, eps)),
                     ", ".join(map(str, ev)), f"{sum(secs) / len(secs):.0f}" if secs else "—",
                     f"{sum(speed) / len(speed):.0f}" if speed else "—", f"{params:,}" if params else "—"])
    return markdown_table(["training regime", "variant", "agents", "env ids", "seeds", "training episodes",
                           "eval episodes per set", "mean training s", "mean episodes/s", "parameters"], rows)


def _parameters(run: Run) -> int | None:
    """The trained parameters of a run's network (its checkpoint rebuilt), or None without a readable one."""
    try:
        actor = load_policy(run.path / str(run.config.get("checkpoint") or "policy.pt"))
    except (KeysRLError, OSError):
        return None
    return sum(p.numel() for p in actor.parameters())
