"""History-aware observations: the HistoryFeatures transform, the networks that read it, the config wiring."""

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.store.checkpoint import CheckpointMismatchError, load_policy, save_checkpoint
from keys_rl.envs import HistoryFeatures, make_env, pose_distances
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.nn import FastGCNPolicyNet, GCNPolicyNet, build_actor, make_actor, policy_net
from keys_rl.world import Ontology, class_vectors
from test_train import tiny_cfg, train_module

WORLD = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}


def _crafted():
    """Poses 0-1-2-3 (a chain), landmark 4 seen from poses 0 and 1, landmark 5 from 1, landmark 6 from 3."""
    edge_index = torch.tensor([[[0, 1, 2, 4, 1, 6, 4], [1, 2, 3, 0, 5, 3, 1]]])
    pose_mask = torch.tensor([[True] * 4 + [False] * 3])
    return TensorDict({K.EDGE_INDEX: edge_index, K.EDGE_MASK: torch.ones(1, 7, dtype=torch.bool),
                       K.POSE_MASK: pose_mask}, batch_size=[1])


def test_visited_and_checked_are_exact_after_two_steps_on_a_crafted_map():
    t = HistoryFeatures()
    td = t._reset(None, _crafted())
    assert td[K.HISTORY].shape == (1, 7, 3) and not td[K.HISTORY].any()
    for action in (0, 1):
        td.set(K.ACTION, torch.tensor([action]))
        td = t._step(td, _crafted())
    visited, checked, distance = td[K.HISTORY][0].unbind(-1)
    assert visited.tolist() == [1, 1, 0, 0, 0, 0, 0]
    assert checked.tolist() == [0, 0, 0, 0, 1, 1, 0]  # landmark 6 is seen from pose 3 only: not checked
    assert not distance.any()  # no distance column without distance=True


def test_features_agree_with_the_env_state_on_random_rollouts():
    env = TransformedEnv(SemanticMapEnv(batch_size=6, seed=3, world=WORLD, privileged=True), HistoryFeatures())
    td = env.reset()
    for _ in range(5):
        td = env.step(env.rand_action(td))
        state = env.base_env._state  # the env's own (privileged) record of visited poses and checked landmarks
        h = td["next", K.HISTORY]
        assert torch.equal(h[..., 0].bool(), state["visited"])
        assert torch.equal(h[..., 1].bool(), state["checked"])
        td = env.step_mdp(td)


def test_distance_column_is_the_normalised_geodesic_distance_from_the_current_pose():
    base = SemanticMapEnv(batch_size=3, seed=1, world=WORLD, start_pose="random")
    env = TransformedEnv(base, HistoryFeatures(distance=True))
    td = env.reset()
    for _ in range(3):
        d = td[K.HISTORY][..., 2]
        pos = base._state["position"]
        full = pose_distances(td.select(K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK), pos)
        full = torch.where(torch.isfinite(full), full, 0.0)
        torch.testing.assert_close(d, full / full.amax(-1, keepdim=True))
        assert (d.gather(1, pos[:, None]) == 0).all() and not d[~td[K.POSE_MASK]].any()
        td = env.step_mdp(env.step(env.rand_action(td)))


def test_window_column_is_the_nearness_of_the_poses_within_the_window_and_zero_elsewhere():
    base = SemanticMapEnv(batch_size=3, seed=1, world=WORLD, start_pose="random")
    env = TransformedEnv(base, HistoryFeatures(distance=True, window=4.0))
    td = env.reset()
    for _ in range(3):
        near = td[K.HISTORY][..., 2]
        pos = base._state["position"]
        full = pose_distances(td.select(K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK), pos)
        expected = torch.where(full < 4.0, 1.0 - full / 4.0, 0.0)
        torch.testing.assert_close(near, expected)
        assert (near.gather(1, pos[:, None]) == 1).all() and not near[~td[K.POSE_MASK]].any()
        assert 0 < int(near.ne(0).sum()) < int(td[K.POSE_MASK].sum())  # local: far fewer nonzero than poses
        td = env.step_mdp(env.step(env.rand_action(td)))


@pytest.mark.parametrize("kw", [{"window": 0.0, "distance": True}, {"window": 3.0}])
def test_window_needs_distance_and_a_positive_size(kw):
    with pytest.raises(KeysRLError, match="history_window"):
        HistoryFeatures(**kw)


def test_distance_needs_path_tracking():
    env = TransformedEnv(SemanticMapEnv(batch_size=2, world=WORLD), HistoryFeatures(distance=True))
    with pytest.raises(Exception, match="measures paths"):
        env.reset()


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("distance", [False, True])
def test_specs(batch, distance):
    base = SemanticMapEnv(batch_size=batch, seed=0, world=WORLD, track_path=distance)
    check_env_specs(TransformedEnv(base, HistoryFeatures(distance=distance)))


def test_partial_reset_keeps_the_other_rows_history():
    env = TransformedEnv(SemanticMapEnv(batch_size=3, seed=0, world=WORLD), HistoryFeatures())
    td = env.step_mdp(env.step(env.rand_action(env.reset())))
    before = td[K.HISTORY].clone()
    td.set("_reset", torch.tensor([[True], [False], [False]]))
    after = env.reset(td)[K.HISTORY]
    assert not after[0].any() and torch.equal(after[1:], before[1:]) and before[1:].any()


def test_make_env_appends_the_transform_only_when_asked():
    cfg = OmegaConf.load("conf/env/paper.yaml")
    cfg.world.update(WORLD)
    assert isinstance(make_env(cfg, batch_size=2), SemanticMapEnv)
    cfg.history, cfg.history_distance = True, True
    env = make_env(cfg, batch_size=2)
    assert isinstance(env, TransformedEnv) and env.transform.distance and env.base_env.track_path
    assert env.reset()[K.HISTORY].shape == (2, env.base_env._num_nodes, 3)
    cfg.history_window = 5
    assert make_env(cfg, batch_size=2).transform.window == 5.0


def test_reference_and_fast_nets_agree_with_history():
    env = TransformedEnv(SemanticMapEnv(batch_size=5, seed=0, world=WORLD, start_pose="random"),
                         HistoryFeatures(distance=True))
    torch.manual_seed(0)
    ref = GCNPolicyNet(class_vectors(env.ontology.classes), gcn_channels=[16, 8], history=True)
    fast = FastGCNPolicyNet(ref.class_vectors, gcn_channels=[16, 8], history=True)
    fast.load_state_dict(ref.state_dict())
    td = env.rollout(6, make_actor(fast), break_when_any_done=False)
    assert td[K.HISTORY].any()
    args = [td[k] for k in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK)]
    mask = td[K.ACTION_MASK]
    a, b = ref(*args, None, td[K.HISTORY]), fast(*args, None, td[K.HISTORY])
    torch.testing.assert_close(a[mask], b[mask], atol=1e-5, rtol=1e-5)
    ga = torch.autograd.grad(a[mask].sum(), list(ref.parameters()))
    gb = torch.autograd.grad(b[mask].sum(), list(fast.parameters()))
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, atol=1e-4, rtol=1e-4)
    # the logits follow the history: the same map and target with other features give other logits
    assert not torch.allclose(ref(*args, None, torch.zeros_like(td[K.HISTORY]))[mask], a[mask])
    with pytest.raises(ConfigError, match="env.history=true"):
        fast(*args)


def test_checkpoint_records_history_and_refuses_a_mismatch(tmp_path):
    onto = Ontology.load("paper")
    actor = build_actor({"history": True}, None, onto)
    assert policy_net(actor).history and K.HISTORY in actor.in_keys
    path = save_checkpoint(tmp_path / "p.pt", actor, model_cfg={"history": True}, vocab_cfg=None, ontology=onto)
    loaded = load_policy(path)
    assert policy_net(loaded).history and K.HISTORY in loaded.in_keys
    with pytest.raises(CheckpointMismatchError, match="model.history"):
        load_policy(path, model_cfg={"history": False})


@pytest.mark.parametrize("extra, field", [(["model.history=true"], "env.history"),
                                          (["env.history=true", "model.history=true", "agents=2"], "agents")])
def test_train_refuses_a_history_net_without_its_inputs_or_in_a_stack(tmp_path, extra, field):
    with pytest.raises(ConfigError, match=field):
        train_module().train(tiny_cfg(tmp_path, *extra))


def test_history_preset_trains_and_evaluates_on_a_tiny_world(tmp_path):
    m = train_module().train(tiny_cfg(tmp_path, "+experiment=history", "train.episodes=256"))
    assert m["train"]["episodes"] == 400 and m["config"]["model"]["history"]  # tiny_cfg's eval.episodes
    assert load_policy(tmp_path / "policy.pt").checkpoint["model"]["history"]


def test_evaluate_observes_the_history_columns_the_checkpoint_was_trained_with(tmp_path, capsys, monkeypatch):
    """A policy trained with the local distance column is evaluated with it, whatever env config is given."""
    import importlib

    ev = importlib.import_module("keys_rl.evaluate.run")
    cfg = tiny_cfg(tmp_path, "+experiment=history", "train.episodes=64", "env.history_distance=true",
                   "env.history_window=5", "eval.env_sets=[]", "eval.baselines=[]")
    train_module().train(cfg)
    seen = []
    real = ev.make_env
    monkeypatch.setattr(ev, "make_env", lambda env_cfg, *a, **k: seen.append(env_cfg) or real(env_cfg, *a, **k))
    plain_env = OmegaConf.merge(cfg.env, {"history": False, "history_distance": False, "history_window": None})
    ev.evaluate(str(tmp_path / "policy.pt"), plain_env, "train", 16, batch_size=16)
    assert seen[-1]["history_distance"] is True and seen[-1]["history_window"] == 5
    assert "trained with env.history_distance=True, env.history_window=5" in capsys.readouterr().out
