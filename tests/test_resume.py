"""Kill a real training process with SIGKILL, resume it, and get the uninterrupted run's weights."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from keys_rl.curves import format_run_summary

TINY = ["env.world.num_poses=40", "env.world.landmarks_min=5", "env.world.landmarks_max=15",
        "env.world.edges_per_landmark=8", "env.unseen_ids.count=4", "train.batch_size=8", "train.episodes=4000",
        "train.snapshot_every=80", "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false", "log.logger=none",
        "train.progress=false", "compute.threads=1", "seed=3"]


def run(run_dir, *extra, wait=True):
    cmd = [sys.executable, "-W", "ignore", "-m", "keys_rl.train", *TINY, f"run_dir={run_dir}",
           f"hydra.run.dir={run_dir}/hydra", *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    if wait:
        out, _ = proc.communicate(timeout=300)
        assert proc.returncode == 0, out
        proc.output = out
    return proc


def weights(run_dir):
    return torch.load(run_dir / "policy.pt", weights_only=True)["state_dict"]


def _as_written_before_issue_31(snap):
    """The snapshot as the code before issue #31 wrote it: the removed running-mean baseline's buffers in the loss
    state, REINFORCE's settings in the ``loss`` group, and the removed options at their defaults in the config
    (``loss.baseline_decay``, ``model.history_gate``)."""
    s = torch.load(snap, weights_only=True)
    s["loss"] = {**s["loss"], "running_return": torch.zeros(10), "running_weight": torch.zeros(10)}
    config = json.loads(s["config"])
    config["loss"] = {"name": "reinforce", "gamma": config["train"].pop("gamma"), "baseline": config["algo"].pop("baseline"),
                      "entropy_coeff": config["algo"].pop("entropy_coeff"), "baseline_decay": 0.9}
    config["model"]["history_gate"] = False
    s["config"] = json.dumps(config)
    torch.save(s, snap)


def test_sigkill_then_resume_gives_the_uninterrupted_weights(tmp_path):
    full, killed = tmp_path / "full", tmp_path / "killed"
    run(full)
    proc = run(killed, wait=False)
    snap = killed / "resume.pt"
    deadline = time.time() + 240
    while time.time() < deadline and not snap.exists():
        time.sleep(0.05)
    assert snap.exists(), "no snapshot was written"
    first = torch.load(snap, weights_only=True)["update"]
    while time.time() < deadline and snap.exists() and torch.load(snap, weights_only=True)["update"] == first:
        time.sleep(0.05)  # kill after at least two snapshots, mid-way between them
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (killed / "policy.pt").exists(), "the run finished before it was killed; make it longer"
    _as_written_before_issue_31(snap)
    run_log = run(killed, "resume=true").output
    resumed = weights(killed)
    reference = weights(full)
    assert "resumed" in run_log  # it did continue from the snapshot, not start over
    assert resumed.keys() == reference.keys()
    for key in reference:
        assert torch.equal(resumed[key], reference[key]), key


def test_non_finite_loss_stops_before_the_update(tmp_path, monkeypatch):
    from hydra import compose, initialize_config_dir
    from pathlib import Path

    from keys_rl.errors import KeysRLError
    from keys_rl.objectives import ReinforceLoss
    from keys_rl.train import train

    real = ReinforceLoss.forward

    def poisoned(self, td, **kwargs):
        out = real(self, td, **kwargs)
        out["loss_objective"] = out["loss_objective"] * float("nan")
        return out

    monkeypatch.setattr(ReinforceLoss, "forward", poisoned)
    with initialize_config_dir(config_dir=str(Path("conf").resolve()), version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, "train.episodes=64", f"run_dir={tmp_path}"])
    with pytest.raises(KeysRLError, match="lower train.lr"):
        train(cfg)
    assert not (tmp_path / "policy.pt").exists()


def test_snapshot_of_another_config_is_not_resumed(tmp_path, capsys):
    from hydra import compose, initialize_config_dir
    from pathlib import Path

    from keys_rl.train import train

    def cfg(*extra):
        with initialize_config_dir(config_dir=str(Path("conf").resolve()), version_base="1.3"):
            return compose("config", overrides=[*TINY, "train.episodes=160", f"run_dir={tmp_path}", *extra])

    train(cfg("train.lr=0.01"))  # leaves resume.pt behind (snapshot at episode 80)
    (tmp_path / "metrics.json").unlink()
    capsys.readouterr()
    train(cfg("train.lr=0.02", "resume=true"))
    out = capsys.readouterr().out
    assert "written by another config: starting over" in out and "resumed" not in out
    (tmp_path / "metrics.json").unlink()
    m = train(cfg("train.lr=0.02", "resume=true"))  # same config as the snapshot now: continues
    assert "resumed" in capsys.readouterr().out
    # the speed counts this process's episodes only; the summary says where it resumed
    t = m["training"]
    assert t["episodes"] == 160 and t["resumed_at"] == 80
    assert abs(t["episodes_per_second"] - 80 / t["seconds"]) < 1e-6 * t["episodes_per_second"]
    assert "resumed at 80: 80 of them" in format_run_summary(m)


def test_resume_without_the_killed_runs_directory_is_refused():
    """A single run with resume=true and no run_dir would start in a new directory with nothing to continue."""
    from hydra import compose, initialize_config_dir
    from pathlib import Path

    from keys_rl.errors import ConfigError
    from keys_rl.train import train

    with initialize_config_dir(config_dir=str(Path("conf").resolve()), version_base="1.3"):
        cfg = compose("config", overrides=[*TINY, "train.episodes=64", "resume=true"])
    with pytest.raises(ConfigError, match="run_dir=<the killed run's directory>"):
        train(cfg)


def test_resume_continues_the_random_start_poses(tmp_path, monkeypatch):
    """env.start_pose=random with a travel cost: the start-pose generator is part of the snapshot, so an
    interrupted and resumed run ends with the uninterrupted run's weights."""
    from test_train import tiny_cfg, train_module

    train = train_module()
    extra = ["env.start_pose=random", "env.travel_cost=0.05", "train.episodes=640", "train.snapshot_every=128",
             "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false", "log.logger=none"]
    train.train(tiny_cfg(tmp_path / "full", *extra))
    real, calls = train.save_snapshot, []

    def interrupt_after_two(*a, **k):
        real(*a, **k)
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt  # as a killed job: the second snapshot is on disk, the run is not finished

    monkeypatch.setattr(train, "save_snapshot", interrupt_after_two)
    with pytest.raises(KeyboardInterrupt):
        train.train(tiny_cfg(tmp_path / "cut", *extra))
    monkeypatch.setattr(train, "save_snapshot", real)
    resumed = train.train(tiny_cfg(tmp_path / "cut", *extra, "resume=true"))
    assert resumed["training"].get("resumed_at"), "the run started over instead of resuming"
    full, cut = weights(tmp_path / "full"), weights(tmp_path / "cut")
    for key in full:
        assert torch.equal(full[key], cut[key]), key
