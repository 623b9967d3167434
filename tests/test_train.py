"""Tests of keys_rl.train / keys_rl.store.checkpoint: a tiny real run, its files, checkpoints, the CLI."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from keys_rl import keys as K
from keys_rl.store.checkpoint import CheckpointMismatchError, load_checkpoint, load_policy, load_weights, save_checkpoint
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.evaluate import evaluate
from keys_rl.nn import build_actor, policy_net
from keys_rl.world import Ontology

ROOT = Path(__file__).resolve().parent.parent
TINY = ["env.world.num_poses=60", "env.world.landmarks_min=8", "env.world.landmarks_max=24",
        "env.world.max_visibility=8", "env.world.edges_per_landmark=8"]


def compose_cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def short_run_weights(run_dir, *overrides):
    """The trained weights of a 128-episode run of the default config (no evaluation) with ``overrides``."""
    from keys_rl.store.checkpoint import load_checkpoint
    from keys_rl.train import train

    train(compose_cfg(f"run_dir={run_dir}", "train.episodes=128", "eval.env_sets=[]", "eval.baselines=[]",
                      "log.plot=false", "log.logger=none", "train.progress=false", "compute.threads=1", *overrides))
    return load_checkpoint(Path(run_dir) / "policy.pt")["state_dict"]


def tiny_cfg(run_dir, *extra):
    return compose_cfg(*TINY, f"run_dir={run_dir}", "train.episodes=1536", "train.batch_size=32", "train.lr=1e-2",
                       "train.progress=false", "log.every=256", "eval.episodes=400", "eval.batch_size=400",
                       "eval.env_sets=[train]", "compute.threads=1", *extra)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("run")
    cfg = tiny_cfg(run_dir)
    return cfg, train_module().train(cfg)


def train_module():
    import keys_rl.train.loop as loop

    return loop


def test_tiny_training_beats_random_on_the_same_episodes(tiny_run):
    cfg, m = tiny_run
    random = evaluate("random", cfg.env, "train", cfg.eval.episodes, seed=cfg.eval.seed,
                      batch_size=cfg.eval.batch_size, progress=False)
    learned, oracle = m["train"], m["baselines"]["oracle"]["train"]
    assert learned["episodes"] == random["episodes"] == 400
    assert learned["success_rate"] > random["success_rate"] + 0.1, (learned["success_rate"], random["success_rate"])
    assert learned["steps_to_target"] < random["steps_to_target"] - 0.5
    assert oracle["steps_to_target"] <= learned["steps_to_target"]
    ratio = m["steps_ratio_to_oracle"]["train"]
    assert ratio == pytest.approx(learned["steps_to_target"] / oracle["steps_to_target"])
    # the training curve itself improves
    first, last = m["curve"][0], m["curve"][-1]
    assert last["success_rate"] > first["success_rate"] and last["episodes"] == 1536


def test_run_directory_contents(tiny_run):
    cfg, m = tiny_run
    run_dir = Path(m["run_dir"])
    saved = json.loads((run_dir / "metrics.json").read_text())
    assert saved["train"]["success_rate"] == pytest.approx(m["train"]["success_rate"])
    assert saved["training"]["episodes"] == 1536 and saved["training"]["updates"] == 48
    png = (run_dir / "training_curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    csv = run_dir / "curves" / "scalars" / "success_rate.csv"
    rows = csv.read_text().strip().splitlines()
    assert len(rows) == len(m["curve"]) == 6
    ckpt = load_checkpoint(run_dir / "policy.pt")
    assert ckpt["config"]["train"]["episodes"] == 1536 and ckpt["extra"]["episodes"] == 1536
    assert ckpt["model"]["gcn_channels"] == [64] and ckpt["ontology"]["name"] == "paper"


def test_checkpoint_round_trip_gives_the_same_policy(tiny_run):
    cfg, m = tiny_run
    actor = load_policy(m["checkpoint"], ontology=Ontology.load("paper"), model_cfg=cfg.model, vocab_cfg=cfg.vocab)
    from keys_rl.envs import make_env

    td = make_env(cfg.env, "unseen_env", batch_size=4, seed=1).reset()
    fresh = build_actor(cfg.model, cfg.vocab, Ontology.load("paper"))
    load_weights(fresh, m["checkpoint"], model_cfg=cfg.model, vocab_cfg=cfg.vocab, ontology=Ontology.load("paper"))
    a = policy_net(actor)(*(td[k] for k in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK)))
    b = policy_net(fresh)(*(td[k] for k in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK)))
    torch.testing.assert_close(a, b)
    # the evaluate entry point accepts the checkpoint path, and gives the run's own numbers
    again = evaluate(m["checkpoint"], cfg.env, "train", cfg.eval.episodes, seed=cfg.eval.seed,
                     batch_size=cfg.eval.batch_size, progress=False)
    assert again["success_rate"] == pytest.approx(m["train"]["success_rate"], abs=0.05)


def test_checkpoint_mismatch_is_refused_with_the_field_named(tmp_path):
    onto = Ontology.load("paper")
    model = {"name": "gcn", "gcn_channels": [64], "mlp_channels": [64, 32], "target_bias": False}
    path = save_checkpoint(tmp_path / "p.pt", build_actor(model, None, onto), model_cfg=model, vocab_cfg=None, ontology=onto)
    with pytest.raises(CheckpointMismatchError, match=r"model\.mlp_channels.*\[64, 32\].*\[32\]"):
        load_policy(path, model_cfg={**model, "mlp_channels": [32]})
    with pytest.raises(CheckpointMismatchError, match=r"vocab\.preprocess.*'center'.*'unit'"):
        load_policy(path, vocab_cfg={"source": "bundled", "preprocess": "unit"})
    other = Ontology.from_dict({"rooms": {"kitchen": ["fridge", "oven"]}, "targets": {"milk": ["fridge"]}})
    with pytest.raises(CheckpointMismatchError, match="class list"):
        load_policy(path, ontology=other)
    unit = build_actor(model, {"preprocess": "unit"}, onto)
    with pytest.raises(CheckpointMismatchError, match="word-vector"):
        load_weights(unit, path)
    bigger = build_actor({**model, "gcn_channels": [32]}, None, onto)
    with pytest.raises(CheckpointMismatchError, match="architecture"):
        load_weights(bigger, path)
    (tmp_path / "junk.pt").write_bytes(b"not a torch file")
    with pytest.raises(KeysRLError, match="weights-only"):
        load_policy(tmp_path / "junk.pt")
    torch.save({"format": "something else"}, tmp_path / "other.pt")
    with pytest.raises(KeysRLError, match="not a keys_rl policy checkpoint"):
        load_policy(tmp_path / "other.pt")


def test_same_seed_same_numbers(tmp_path):
    runs = [train_module().train(tiny_cfg(tmp_path / str(i), "train.episodes=128", "eval.episodes=64",
                                          "eval.baselines=[]", "log.plot=false", "log.logger=none"))
            for i in range(2)]
    assert runs[0]["curve"] == runs[1]["curve"]
    assert runs[0]["train"]["success_rate"] == runs[1]["train"]["success_rate"]


def test_presets_and_config_errors(tmp_path):
    cfg = compose_cfg("+experiment=paper_faithful")
    assert (cfg.train.lr, cfg.train.batch_size, cfg.algo.baseline) == (1e-4, 1, "none")
    default = compose_cfg()
    assert default.train.episodes == 50000 and default.env.id == 0 and default.vocab.source == "bundled"
    with pytest.raises(ConfigError, match="train.batch_size"):
        train_module().train(tiny_cfg(tmp_path, "train.batch_size=0"))
    with pytest.raises(ConfigError, match="algo.baseline"):
        train_module().train(tiny_cfg(tmp_path, "algo.baseline=median"))


def test_cli_user_error_exits_2_with_one_paragraph(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "keys_rl.train", "train.episodes=0", f"run_dir={tmp_path}",
                           f"hydra.run.dir={tmp_path}"], capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert "train.episodes=0 is invalid" in proc.stderr and "Traceback" not in proc.stderr


def test_a_typo_in_an_override_key_names_the_close_key_and_exits_2(capsys):
    from keys_rl.cli import check_overrides

    for argv, want in ((["train.episods=10"], "train.episodes"), (["seed=1", "train.gama=0.9"], "train.gamma"),
                       (["-m", "+experiment=paper_small", "seed=0,1", "env.world.num_pose=5"], "env.world.num_poses")):
        with pytest.raises(SystemExit) as exc:
            check_overrides("config", argv)
        assert exc.value.code == 2
        err = " ".join(capsys.readouterr().err.split())
        assert err.startswith("error: unknown config key") and f"did you mean {want}" in err
    # valid command lines pass untouched: group choices, sweeps, additions, hydra settings
    for argv in (["train.episodes=10", "vocab=bundled", "+experiment=pretrained", "proxy.steps=5"],
                 ["-m", "+experiment=paper", "variant=scratch,pretrained", "seed=range(0,3)", "hydra/launcher=joblib",
                  "hydra.launcher.n_jobs=2", "+new_key=1", "agents=2"]):
        assert check_overrides("config", argv) is None
    assert check_overrides("evaluate", ["policy=random", "eval.episodes=3"]) is None
    # a shared fragment of a group (conf/algo/_actor_critic.yaml, all ??? on its own) is no choice
    for argv in (["algo=_actor_critic"], ["-m", "algo=ppo,_actor_critic"]):
        with pytest.raises(SystemExit) as exc:
            check_overrides("config", argv)
        assert exc.value.code == 2
        err = " ".join(capsys.readouterr().err.split())
        assert "algo=_actor_critic is not an option" in err and "algo=a2c, ppo, reinforce" in err
    # a misspelt group option is answered with the closest ones, as typed (with its +), before Hydra starts
    for argv, want in ((["proxy=fast_transfr"], "did you mean proxy=fast_transfer?"),
                       (["-m", "+experiment=paper_smal", "seed=0,1"], "did you mean +experiment=paper_small"),
                       (["-m", "algo=reinforce,ppp"], "did you mean algo=ppo?")):
        with pytest.raises(SystemExit) as exc:
            check_overrides("config", argv)
        assert exc.value.code == 2
        err = " ".join(capsys.readouterr().err.split())
        assert "is not an option: there is no conf/" in err and want in err, err
    # options that Hydra finds on a user's search path are left to Hydra; a new key's value is no group option
    assert check_overrides("config", ["proxy=mine", "hydra.searchpath=[file:///elsewhere]"]) is None
    assert check_overrides("config", ["+note=_draft"]) is None


def test_a_misspelt_baseline_is_refused_before_training(tmp_path, monkeypatch):
    """eval.baselines=[oracle_prio] names eval.baselines and the closest name, and no episode is trained first."""
    train = train_module()
    monkeypatch.setattr(train, "rollout_episodes", lambda *a, **k: pytest.fail("trained before checking eval.baselines"))
    with pytest.raises(ConfigError, match=r"eval\.baselines=.*did you mean eval\.baselines=\[oracle,oracle_prior\]"):
        train.train(tiny_cfg(tmp_path, "eval.baselines=[oracle,oracle_prio]"))
