"""Tests of keys_rl.report on a fake sweep directory: pooled numbers, statuses, CLI errors."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from keys_rl.cli import write_failure
from keys_rl.errors import KeysRLError
from keys_rl.evaluate.episodes import summarize
from keys_rl.world import Ontology, load_vectors
from keys_rl.report import (collect, expected_jobs, pool, pooled_summary, run_status, unseen_class_similarity,
                            write_report)

ROOT = Path(__file__).resolve().parent.parent
ONTO = Ontology.load("paper")
SETS = ["train", "unseen_env", "unseen_classes"]
GRID = {"env.id": "0,1", "variant": "scratch,pretrained,target_blind"}
TASK = ["+experiment=paper_small"]
#: success probability per (policy, env set); baselines share each env's episodes
SKILL = {"scratch": 0.8, "pretrained": 0.9, "target_blind": 0.5, "random": 0.3, "oracle": 0.99, "oracle_paper": 0.97,
         "oracle_prior": 0.95, "oracle_blind": 0.7}
BASELINES = ("random", "oracle", "oracle_paper", "oracle_prior", "oracle_blind")


def episodes(rng, p, n, env_set):
    """Per-episode results of one policy on one set: success, steps, target class ids."""
    names = list(ONTO.unseen_targets if env_set == "unseen_classes" else ONTO.targets)
    target = torch.tensor([ONTO.class_id(names[i]) for i in rng.integers(0, len(names), n)])
    success = torch.from_numpy(rng.random(n) < p)
    steps = torch.where(success, torch.from_numpy(rng.integers(1, 11, n)), torch.tensor(10))
    return {"success": success, "steps": steps, "target": target, "env_id": torch.zeros(n, dtype=torch.long)}


def write_run(root, env_id, variant, rng, n=200, raw=None):
    run = root / "fixed" / variant / f"env{env_id}_seed0"
    (run / ".hydra").mkdir(parents=True)
    cfg = {"variant": variant, "seed": 0, "pretrained": "auto" if variant == "pretrained" else None,
           "env": {"id": env_id, "fresh_layouts": False, "ontology": "paper"},
           "vocab": {"source": "bundled", "path": None, "preprocess": "raw"},
           "model": {"name": "gcn", "target_blind": variant == "target_blind"},
           "eval": {"episodes": n, "env_sets": SETS, "seed": 100000}}
    (run / ".hydra" / "config.yaml").write_text(yaml.safe_dump(cfg))
    (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([f"env.id={env_id}", f"variant={variant}", *TASK]))
    return run, cfg


def complete_run(root, env_id, variant, rng, raw, base_cache, n=200):
    run, cfg = write_run(root, env_id, variant, rng, n)
    m = {"baselines": {b: {} for b in BASELINES}, "training": {"episodes": 4000, "seconds": 10.0}}
    for s in SETS:
        ep = episodes(rng, SKILL[variant], n, s)
        raw.setdefault((variant, s), []).append(ep)
        m[s] = summarize(ep, ONTO, "policy.pt", s, {"seed": 100000, "env_ids": [env_id] if s == "train" else [1000]})
        for b in m["baselines"]:
            key = (b, s, env_id if s == "train" else "held-out")
            if key not in base_cache:  # the same episodes for every run of this environment
                base_cache[key] = episodes(rng, SKILL[b], n, s)
                raw.setdefault((b, s), []).append(base_cache[key])
            m["baselines"][b][s] = summarize(base_cache[key], ONTO, b, s, {
                "seed": 100000, "env_ids": [env_id] if s == "train" else [1000], "budget": 10})
            m["baselines"][b][s]["env_ids"] = [env_id] if s == "train" else list(range(1000, 1100))
    m["curve"] = [{"episodes": e, "return": 0.1 * k, "success_rate": min(1, 0.2 * k), "steps_to_target": 5 - k,
                   "loss": 0.0, "entropy": 1.0} for k, e in enumerate((1000, 2000, 3000, 4000), 1)]
    (run / "metrics.json").write_text(json.dumps(m))
    return run


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    """2 envs x 3 variants: 4 complete runs, pretrained/env1 failed, target_blind/env1 missing."""
    root = tmp_path_factory.mktemp("sweep")
    (root / "multirun.yaml").write_text(yaml.safe_dump(
        {"hydra": {"sweeper": {"params": GRID}, "overrides": {"task": TASK, "hydra": []}}, "seed": 0}))
    rng = np.random.default_rng(0)
    raw, cache = {}, {}
    for env_id, variant in ((0, "scratch"), (1, "scratch"), (0, "pretrained"), (0, "target_blind")):
        complete_run(root, env_id, variant, rng, raw, cache)
    failed, _ = write_run(root, 1, "pretrained", rng)
    try:
        raise KeysRLError("pretrained=auto: the proxy checkpoint is corrupt")
    except KeysRLError as err:
        write_failure(failed, err, ["env.id=1", "variant=pretrained", *TASK])
    return root, raw


def cell(values_success, values_steps):
    """The expected table cell strings from the raw per-episode data."""
    s = values_success.double().numpy()
    st = values_steps.double().numpy()
    return f"{s.mean():.2f} ± {s.std():.2f}", f"{st.mean():.2f} ± {st.std():.2f}"


def concat(eps):
    success = torch.cat([e["success"] for e in eps])
    steps = torch.cat([e["steps"][e["success"]] for e in eps])
    return success, steps


def test_pool_equals_the_statistics_of_all_episodes():
    rng = np.random.default_rng(1)
    groups = [rng.normal(size=n) for n in (5, 17, 1)]
    mean, std, n = pool([(len(g), g.mean(), g.std()) for g in groups])
    allv = np.concatenate(groups)
    assert n == 23 and mean == pytest.approx(allv.mean()) and std == pytest.approx(allv.std())
    assert math.isnan(pool([(0, 1.0, 0.0), (3, None, None)])[0])


def test_statuses_and_the_expected_grid(sweep):
    root, _ = sweep
    jobs = expected_jobs(root)
    assert len(jobs) == 6 and all("+experiment=paper_small" in j for j in jobs)
    s = collect(root)
    status = {r.name: r.status for r in s.runs}
    assert status == {"fixed/scratch/env0_seed0": "complete", "fixed/scratch/env1_seed0": "complete",
                      "fixed/pretrained/env0_seed0": "complete", "fixed/target_blind/env0_seed0": "complete",
                      "fixed/pretrained/env1_seed0": "failed"}
    assert s.missing == [["env.id=1", "variant=target_blind", "+experiment=paper_small"]]
    failed = next(r for r in s.runs if r.status == "failed")
    assert "KeysRLError" in failed.reason and "corrupt" in failed.reason
    # a started run without metrics.json is incomplete; one with a truncated metrics.json too
    run = root.parent / "lone"
    (run / ".hydra").mkdir(parents=True)
    (run / ".hydra" / "config.yaml").write_text("eval: {env_sets: [train]}\n")
    assert run_status(run)[0] == "incomplete"
    (run / "metrics.json").write_text('{"train": {"succ')
    status, _, reason = run_status(run)
    assert status == "incomplete" and "unreadable" in reason


def test_tables_pool_episodes_like_the_paper(sweep):
    root, raw = sweep
    out = root.parent / "report_out"
    text = write_report(root, out).read_text()
    t1 = text.split("### Table 1")[1].split("### Table 2")[0]
    t2 = text.split("### Table 2")[1].split("####")[0]
    for policy, title in (("scratch", "no pre-training"), ("pretrained", "pre-training"),
                          ("target_blind", "target-blind"), ("random", "random"), ("oracle", "oracle")):
        for s, table in (("train", t1), ("unseen_env", t1), ("unseen_classes", t2)):
            success, steps = concat(raw[(policy, s)])
            cs, cst = cell(success, steps)
            assert cs in table, (policy, s, cs)
            assert cst in table, (policy, s, cst)
    # the over-agents spread: two scratch agents -> sample std of their two success rates
    rates = [e["success"].double().mean().item() for e in raw[("scratch", "train")]]
    assert f"(± {np.std(rates, ddof=1):.2f})" in t1
    # agents / episodes: 2 scratch agents x 200; the random baseline on train: 2 environments' sets
    header = [c.strip() for c in t1.strip().splitlines()[2].split("|")[1:-1]]
    counts = next(line for line in t1.splitlines() if "agents / episodes" in line)
    cells = [c.strip() for c in counts.split("|")[1:-1]]
    assert cells[header.index("no pre-training")] == "2 / 400" and cells[header.index("random")] == "2 / 400"
    assert cells[header.index("pre-training")] == "1 / 200"
    # held-out baselines are one episode set shared by every agent: counted once
    t2_counts = [c.strip() for c in next(ln for ln in t2.splitlines() if "agents / episodes" in ln).split("|")[1:-1]]
    assert t2_counts[header.index("oracle")] == "1 / 200"


def _pooled(raw, policy, env_set):
    success, steps = concat(raw[(policy, env_set)])
    return success.double().mean().item(), steps.double().mean().item()


def test_steps_ratios_to_the_ceilings_and_what_the_target_earns(sweep):
    root, raw = sweep
    text = (root.parent / "report_out" / "report.md").read_text()
    t1 = text.split("### Table 1")[1].split("### Table 2")[0]
    header = [c.strip() for c in t1.strip().splitlines()[2].split("|")[1:-1]]
    for b, title in (("oracle", "oracle"), ("oracle_prior", "prior oracle")):
        row = next(ln for ln in t1.splitlines() if f"steps ÷ {title} |" in ln)  # the first set's row: train
        cells = [c.strip() for c in row.split("|")[1:-1]]
        expect = _pooled(raw, "scratch", "train")[1] / _pooled(raw, b, "train")[1]
        assert cells[header.index("no pre-training")] == f"{expect:.2f}"
        assert cells[header.index(title)] == "—"
    earns = text.split("### What the target earns")[1].split("###")[0]
    for s, title in (("train", "training environment"), ("unseen_classes", "unseen environments, unseen classes")):
        row = next(ln for ln in earns.splitlines() if ln.startswith(f"| **{title}** |"))
        (ls, lst), (bs, bst) = _pooled(raw, "scratch", s), _pooled(raw, "target_blind", s)
        (os_, ost), (obs, obst) = _pooled(raw, "oracle", s), _pooled(raw, "oracle_blind", s)
        fmt = lambda a, b: f"{a:+.2f} / {b:+.2f}".replace("-", "−")  # noqa: E731
        cells = [c.strip() for c in row.split("|")[1:-1]]
        assert cells[1] == fmt(ls - bs, lst - bst)  # no pre-training − target-blind
        assert fmt(os_ - obs, ost - obst) in cells  # oracle − oracle_blind
        # the captured share exists only where knowing the target saves the oracle steps, else "—"
        assert cells[-1] == (f"{(bst - lst) / (obst - ost):.2f}" if ost < obst else "—")


def test_unseen_class_table_names_nearest_training_class(sweep):
    root, raw = sweep
    text = (root.parent / "report_out" / "report.md").read_text()
    sim_part = text.split("#### Unseen classes")[1].split("###")[0]
    wv = load_vectors({"source": "bundled"})
    for name in ("cellphone", "butter", "wallet"):
        nearest, cos = wv.nearest(name, k=1, among=list(ONTO.targets))[0]
        row = next(line for line in sim_part.splitlines() if line.startswith(f"| {name} |"))
        assert f"| {nearest} | {cos:.2f} |" in row
    sim = unseen_class_similarity({"env": {"ontology": "paper"}, "vocab": {"source": "bundled"}})
    assert set(sim) == set(ONTO.unseen_targets)
    # per-class success of the pre-trained agent on butter, from the raw episodes
    eps = raw[("pretrained", "unseen_classes")][0]
    sel = eps["target"] == ONTO.class_id("butter")
    row = next(line for line in sim_part.splitlines() if line.startswith("| butter |"))
    steps = eps["steps"][sel & eps["success"]].double().mean().item()
    assert f"| {eps['success'][sel].double().mean().item():.2f} / {steps:.2f} |" in row
    assert "r(cosine, success)" in sim_part and "What the target's word vector earns" in sim_part


def test_failed_and_missing_runs_are_listed_and_figures_written(sweep):
    root, _ = sweep
    out = root.parent / "report_out"
    text = (out / "report.md").read_text()
    runs = text.split("## Runs: missing, failed, incomplete")[1]
    assert "Grid points expected: 6" in runs and "complete: 4" in runs and "failed: 1" in runs and "missing: 1" in runs
    assert "| fixed/pretrained/env1_seed0 | failed |" in runs and "corrupt" in runs
    assert "| — | missing | env.id=1 variant=target_blind +experiment=paper_small |" in runs
    for name in ("training_curves_fixed", "success_steps_fixed", "classwise_seen_fixed", "classwise_unseen_fixed",
                 "similarity_fixed"):
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f"figures/{name}.png" in text


def test_box_plot_statistics_come_from_the_steps_histogram():
    from keys_rl.report.figures import _box_stats

    steps = np.array([1, 1, 1, 2, 2, 3, 5, 10])
    st = _box_stats(np.bincount(steps).tolist())
    assert st["med"] == pytest.approx(np.median(steps)) and st["mean"] == pytest.approx(steps.mean())
    assert (st["q1"], st["q3"]) == pytest.approx(tuple(np.percentile(steps, [25, 75])))
    assert st["fliers"] == [10] and st["whishi"] == 5
    s = summarize({"success": torch.tensor([True, True, False]), "steps": torch.tensor([2, 2, 10]),
                   "target": torch.tensor([1, 1, 1]), "env_id": torch.tensor([0, 0, 0])}, ONTO, "x", "train")
    assert pooled_summary([s, s])["steps_hist"] == [0, 0, 4]


def test_empty_or_missing_sweep_dir_is_a_user_error(tmp_path):
    with pytest.raises(KeysRLError, match="holds no training runs"):
        collect(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "keys_rl.report", str(tmp_path)], capture_output=True, text=True,
                          cwd=ROOT)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "holds no training runs" in " ".join(proc.stderr.split())
    proc = subprocess.run([sys.executable, "-m", "keys_rl.report", str(tmp_path / "nope")], capture_output=True,
                          text=True, cwd=ROOT)
    assert proc.returncode == 2 and "does not exist" in " ".join(proc.stderr.split())
