"""The experiment grid: presets compose, submitit_local runs a 2x2 grid, failures stay isolated, re-runs skip."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir

from keys_rl.report import collect, expected_jobs, write_report

ROOT = Path(__file__).resolve().parent.parent
TINY = ["env.world.num_poses=60", "env.world.landmarks_min=8", "env.world.landmarks_max=24",
        "env.world.max_visibility=8", "env.world.edges_per_landmark=8"]
#: a few seconds per job: tiny maps, 64 training episodes, 20 evaluation episodes per set
FAST = [*TINY, "train.episodes=64", "train.batch_size=32", "log.every=32", "eval.episodes=20", "eval.batch_size=20",
        "eval.baselines=[random,oracle]", "log.plot=false", "env.unseen_ids.count=2"]


def compose_cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides), return_hydra_config=True)


def test_paper_preset_is_the_papers_grid_and_protocol():
    cfg = compose_cfg("+experiment=paper")
    params = cfg.hydra.sweeper.params
    assert (params["env.id"], params["seed"]) == ("range(0,20)", "range(0,10)")
    assert params["variant"] == "scratch,pretrained,target_blind"
    assert cfg.train.episodes == 50000 and cfg.eval.episodes == 1000 and cfg.compute.threads == 1
    assert list(cfg.eval.env_sets) == ["train", "unseen_env", "unseen_classes"]
    assert list(cfg.eval.baselines) == ["random", "oracle", "oracle_paper"]
    assert cfg.env.unseen_ids.count * 10 == cfg.eval.episodes  # 100 held-out maps x 10 targets
    assert cfg.variant == "scratch" and cfg.pretrained is None and cfg.model.target_blind is False
    assert cfg.layouts == "fixed" and cfg.env.fresh_layouts is False and cfg.skip_existing is True
    assert cfg.hydra.sweep.dir == "outputs/sweeps/paper"
    assert cfg.hydra.sweep.subdir == "fixed/scratch/env0_seed0"


@pytest.mark.parametrize("variant", ["scratch", "pretrained", "target_blind"])
def test_variants_and_regimes_compose(variant):
    cfg = compose_cfg("+experiment=paper_small", f"variant={variant}", "layouts=fresh", "env.id=3", "seed=2")
    assert cfg.hydra.sweeper.params["env.id"] == "range(0,4)" and cfg.hydra.sweeper.params["seed"] == "range(0,3)"
    assert cfg.train.episodes < 50000 and cfg.eval.episodes < 1000 and cfg.hydra.sweep.dir == "outputs/sweeps/paper_small"
    assert cfg.env.fresh_layouts is True and cfg.hydra.sweep.subdir == f"fresh/{variant}/env3_seed2"
    assert cfg.model.target_blind is (variant == "target_blind")
    if variant == "pretrained":  # experiment/pretrained: pre-trained network, shorter proxy task, own location
        assert cfg.pretrained == "auto" and cfg.proxy.steps == 500 and cfg.pretrained_dir == "outputs/pretrained_small"
    else:
        assert cfg.pretrained is None


def test_slurm_launcher_preset_composes():
    cfg = compose_cfg("+experiment=paper", "hydra/launcher=slurm", "hydra.launcher.partition=cpu")
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher") and launcher.cpus_per_task == 1 == cfg.compute.threads
    assert launcher.partition == "cpu" and launcher.timeout_min >= 30


def test_expected_grid_of_the_small_preset(tmp_path):
    cfg = compose_cfg("+experiment=paper_small")
    from omegaconf import OmegaConf

    hydra = {"sweeper": {"params": OmegaConf.to_container(cfg.hydra.sweeper.params)},
             "overrides": {"task": ["+experiment=paper_small"]}}
    (tmp_path / "multirun.yaml").write_text(yaml.safe_dump({"hydra": hydra}))
    jobs = expected_jobs(tmp_path)
    assert len(jobs) == 4 * 3 * 3
    assert ["env.id=3", "seed=2", "variant=target_blind", "+experiment=paper_small"] in jobs


def _train(args, *, timeout=240):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "HYDRA_FULL_ERROR": "0"}
    return subprocess.run([sys.executable, "-m", "keys_rl.train", "-m", *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=timeout)


def test_submitit_local_grid_then_failure_isolation_and_skipping(tmp_path):
    """2 envs x 2 variants with submitit_local; then, with the basic launcher, a grid whose first point is
    bad: it fails alone, and the finished points after it are skipped, not retrained."""
    sweep = tmp_path / "sweep"
    common = [f"hydra.sweep.dir={sweep}", "+experiment=paper_small", "seed=0", *FAST]
    proc = _train(["hydra/launcher=submitit_local", "env.id=0,1", "variant=scratch,target_blind", *common])
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = collect(sweep)
    assert s.expected == 4 and not s.missing and len(s.complete) == 4, [(r.name, r.reason) for r in s.runs]
    assert sorted(r.name for r in s.complete) == [
        "fixed/scratch/env0_seed0", "fixed/scratch/env1_seed0", "fixed/target_blind/env0_seed0",
        "fixed/target_blind/env1_seed0"]
    blind = next(r for r in s.complete if r.variant == "target_blind")
    assert blind.metrics["training"]["episodes"] == 64 and blind.config["model"]["target_blind"] is True
    assert blind.metrics["config"]["model"]["target_blind"] is True
    stamps = {r.name: (r.path / "metrics.json").stat().st_mtime_ns for r in s.complete}

    # env.id=1000 lies in the held-out range: a user error in the first job of the sweep
    proc = _train(["hydra/launcher=basic", "env.id=1000,0,1", "variant=scratch", *common])
    assert proc.returncode == 1 and "SweepJobError" in proc.stderr and "env.id=1000" in proc.stderr
    assert proc.stdout.count("skipping") == 2, proc.stdout[-2000:]
    s = collect(sweep)
    failed = [r for r in s.runs if r.status == "failed"]
    assert [r.name for r in failed] == ["fixed/scratch/env1000_seed0"] and "env.id" in failed[0].reason
    assert {r.name: (r.path / "metrics.json").stat().st_mtime_ns for r in s.complete} == stamps
    info = json.loads((failed[0].path / "failed.json").read_text())
    assert info["user_error"] is True and "env.id=1000" in info["overrides"] and info["error_type"] == "ConfigError"
    text = write_report(sweep, figures=False).read_text()
    assert "| fixed/scratch/env1000_seed0 | failed |" in text and "target-blind" in text


def test_stacked_grid_trains_agents_per_job_and_the_report_sees_every_agent(tmp_path):
    """+experiment=paper_stacked: one joblib job per grid point trains its seeds as a stack."""
    cfg = compose_cfg("+experiment=paper_stacked")
    assert cfg.agents == 10 and cfg.hydra.sweeper.params["seed"] == "0"
    assert cfg.hydra.sweep.subdir == "fixed/scratch/env0_agents10"
    sweep = tmp_path / "sweep"
    proc = _train(["hydra/launcher=joblib", "hydra.launcher.n_jobs=2", f"hydra.sweep.dir={sweep}",
                   "+experiment=paper_stacked", "agents=2", "env.id=0,1", "variant=scratch", *FAST])
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = collect(sweep)
    assert s.expected == 2 and not s.missing and not s.extra, [(r.name, r.reason) for r in s.runs]
    assert sorted(r.name for r in s.complete) == [
        "fixed/scratch/env0_agents2/agent0_env0_seed0", "fixed/scratch/env0_agents2/agent1_env0_seed1",
        "fixed/scratch/env1_agents2/agent0_env1_seed0", "fixed/scratch/env1_agents2/agent1_env1_seed1"]
    assert {r.metrics["config"]["seed"] for r in s.complete} == {0, 1}
