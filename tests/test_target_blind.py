"""The target-blind control network, its checkpoint check, and skip_existing on a changed config."""

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from keys_rl import keys as K
from keys_rl.store.checkpoint import CheckpointMismatchError, load_checkpoint, load_policy, load_weights, save_checkpoint
from keys_rl.envs import make_env
from keys_rl.nn import GCNPolicyNet, build_actor, policy_net
from keys_rl.world import Ontology, class_vectors

ROOT = Path(__file__).resolve().parent.parent
ONTO = Ontology.load("paper")
MODEL = {"name": "gcn", "gcn_channels": [64], "mlp_channels": [64, 32], "target_bias": False}
TINY = ["env.world.num_poses=60", "env.world.landmarks_min=8", "env.world.landmarks_max=24",
        "env.world.max_visibility=8", "env.world.edges_per_landmark=8"]


def logits(net, td, target):
    return net(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK], target, td[K.ACTION_MASK])


@pytest.fixture(scope="module")
def obs():
    from omegaconf import OmegaConf

    env_cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    env_cfg.world.num_poses, env_cfg.world.landmarks_min, env_cfg.world.landmarks_max = 80, 10, 30
    return make_env(env_cfg, "train", batch_size=3, seed=0).reset()


def test_target_blind_logits_ignore_the_target(obs):
    torch.manual_seed(0)
    net = GCNPolicyNet(class_vectors(list(ONTO.classes)), target_blind=True)
    keys, milk = torch.full((3,), ONTO.class_id("keys")), torch.full((3,), ONTO.class_id("milk"))
    torch.testing.assert_close(logits(net, obs, keys), logits(net, obs, milk))
    # the same weights without the switch do read the target
    seeing = GCNPolicyNet(class_vectors(list(ONTO.classes)))
    seeing.load_state_dict(net.state_dict())
    assert not torch.allclose(logits(seeing, obs, keys), logits(seeing, obs, milk))
    # zeroing z_target is the same as a zero target word vector (no target bias)
    zero = GCNPolicyNet(class_vectors(list(ONTO.classes)))
    zero.load_state_dict(net.state_dict())
    zero.class_vectors[ONTO.class_id("keys")] = 0.0
    torch.testing.assert_close(logits(zero, obs, keys)[obs[K.ACTION_MASK]], logits(net, obs, keys)[obs[K.ACTION_MASK]])


def test_target_blind_is_an_architecture_field_of_checkpoints(tmp_path, obs):
    blind_cfg = {**MODEL, "target_blind": True}
    actor = build_actor(blind_cfg, None, ONTO)
    assert policy_net(actor).target_blind
    path = save_checkpoint(tmp_path / "blind.pt", actor, model_cfg=blind_cfg, vocab_cfg=None, ontology=ONTO)
    assert load_checkpoint(path)["model"]["target_blind"] is True
    restored = policy_net(load_policy(path, model_cfg=blind_cfg))
    assert restored.target_blind
    with pytest.raises(CheckpointMismatchError, match=r"model\.target_blind.*True.*False"):
        load_weights(build_actor(MODEL, None, ONTO), path, model_cfg=MODEL)
    # checkpoints written before the field existed read as target_blind=False
    payload = load_checkpoint(path)
    payload["model"].pop("target_blind")
    old = tmp_path / "old.pt"
    torch.save({**payload, "state_dict": payload["state_dict"]}, old)
    assert not policy_net(load_policy(old, model_cfg=MODEL)).target_blind


def _cfg(run_dir, *extra):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=[*TINY, f"run_dir={run_dir}", "train.episodes=64", "train.batch_size=32",
                                            "train.progress=false", "log.every=32", "eval.episodes=16",
                                            "eval.batch_size=16", "eval.env_sets=[train]", "eval.baselines=[]",
                                            "log.plot=false", "log.logger=none", "compute.threads=1", *extra])


def test_skip_existing_only_when_the_config_is_the_same(tmp_path, capsys):
    from keys_rl.train import train

    first = train(_cfg(tmp_path))
    stamp = (tmp_path / "metrics.json").stat().st_mtime_ns
    again = train(_cfg(tmp_path, "compute.threads=2"))  # a volatile field: still the same run
    assert "skipping" in capsys.readouterr().out
    assert again == json.loads((tmp_path / "metrics.json").read_text())
    assert again["train"]["success_rate"] == first["train"]["success_rate"]
    assert (tmp_path / "metrics.json").stat().st_mtime_ns == stamp
    changed = train(_cfg(tmp_path, "train.lr=1e-2"))
    assert "another config (train.lr)" in capsys.readouterr().out
    assert changed["config"]["train"]["lr"] == 1e-2 and (tmp_path / "metrics.json").stat().st_mtime_ns != stamp
    train(_cfg(tmp_path, "train.lr=1e-2", "skip_existing=false"))
    assert "skipping" not in capsys.readouterr().out
    # a run recorded before the compute group (keys_rl.config_keys.LEGACY_MODES) counts as the mode its settings gave
    old = json.loads((tmp_path / "metrics.json").read_text())
    compute = old["config"].pop("compute")
    old["config"].update(threads=compute["threads"], device="cpu", malloc_reuse=True,
                         deterministic_algorithms=compute["deterministic_algorithms"])
    old["config"]["train"]["reuse_logits"] = True  # model.dedup_nodes / loss.normalisers absent: their old defaults
    (tmp_path / "metrics.json").write_text(json.dumps(old))
    stamp = (tmp_path / "metrics.json").stat().st_mtime_ns
    train(_cfg(tmp_path, "train.lr=1e-2", "compute=fast"))  # what such a run computed with: skipped
    assert "skipping" in capsys.readouterr().out and (tmp_path / "metrics.json").stat().st_mtime_ns == stamp
    train(_cfg(tmp_path, "train.lr=1e-2", "compute=fastest"))  # but not with another mode
    assert "another config (compute.name)" in capsys.readouterr().out
