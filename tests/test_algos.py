"""algo=ppo|a2c (keys_rl.algos) and the critic (keys_rl.nn.critic): end to end via the Hydra config, and their parts."""

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from test_train import compose_cfg, tiny_cfg, train_module

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.algos import EpisodeTracker, load_critic
from keys_rl.errors import ConfigError
from keys_rl.evaluate import evaluate
from keys_rl.nn import build_actor, build_critic, policy_net
from keys_rl.report.runs import Run

MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}
#: each algorithm on the tiny world of tests/test_train.py, small batches
ALGO_OVERRIDES = {
    "ppo": ["algo=ppo", "algo.frames_per_batch=640", "algo.minibatch_size=320", "algo.epochs=3", "train.episodes=1200"],
    "a2c": ["algo=a2c", "algo.frames_per_batch=160", "algo.minibatch_size=160", "train.episodes=1200"],
}


@pytest.fixture(scope="module", params=sorted(ALGO_OVERRIDES))
def algo_run(request, tmp_path_factory):
    run_dir = tmp_path_factory.mktemp(request.param)
    cfg = tiny_cfg(run_dir, *ALGO_OVERRIDES[request.param])
    return request.param, cfg, train_module().train(cfg)


def test_actor_critic_learns_beyond_random_and_records_its_algo(algo_run):
    algo, cfg, m = algo_run
    random = evaluate("random", cfg.env, "train", cfg.eval.episodes, seed=cfg.eval.seed,
                      batch_size=cfg.eval.batch_size, progress=False)
    learned = m["train"]
    assert learned["episodes"] == random["episodes"] == cfg.eval.episodes
    assert learned["success_rate"] > random["success_rate"] + 0.2, (algo, learned["success_rate"], random["success_rate"])
    assert learned["steps_to_target"] < random["steps_to_target"] - 0.5
    on_disk = json.loads((Path(m["run_dir"]) / "metrics.json").read_text())
    assert on_disk["training"]["algo"] == algo and on_disk["config"]["algo"]["name"] == algo
    assert on_disk["training"]["episodes"] >= cfg.train.episodes
    assert on_disk["curve"] and on_disk["curve"][-1]["success_rate"] > on_disk["curve"][0]["success_rate"]


def test_the_critic_is_saved_beside_the_policy_and_reloads(algo_run):
    algo, cfg, m = algo_run
    actor = build_actor(cfg.model, cfg.vocab, SemanticMapEnv(batch_size=1).ontology)
    critic = load_critic(f"{m['run_dir']}/critic.pt", actor)
    td = SemanticMapEnv(batch_size=3, world=OmegaConf.to_container(cfg.env.world), seed=1).reset()
    value = critic(td)[K.STATE_VALUE]
    assert value.shape == (3, 1) and torch.isfinite(value).all()
    saved = torch.load(f"{m['run_dir']}/critic.pt", weights_only=True)["state_dict"]
    assert saved.keys() == critic.state_dict().keys()
    assert all(torch.equal(saved[k], v) for k, v in critic.state_dict().items())  # the trained weights, not fresh ones


def test_report_gives_each_algorithm_its_own_column():
    base = {"variant": "scratch", "env": {"id": 0}}
    cols = [Run(path=None, name="x", status="complete", config={**base, "algo": {"name": a}}, overrides=[]).variant
            for a in ("reinforce", "ppo", "a2c")]
    assert cols == ["scratch", "scratch/ppo", "scratch/a2c"]
    assert Run(path=None, name="x", status="complete", config=base, overrides=[]).variant == "scratch"


@pytest.mark.parametrize("override, field", [("agents=2", "agents"),
                                             ("algo.frames_per_batch=100", "algo.frames_per_batch"),
                                             ("algo.max_seconds=0", "algo.max_seconds"),
                                             ("+experiment=history", "model.history")])
def test_unsupported_settings_are_refused_with_the_field(tmp_path, override, field):
    cfg = tiny_cfg(tmp_path, "algo=ppo", override)
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        train_module().train(cfg)


def test_default_algo_is_reinforce():
    assert compose_cfg().algo.name == "reinforce"


@pytest.mark.parametrize("share", [False, True])
def test_critic_trunk_separate_or_shared(share):
    env = SemanticMapEnv(batch_size=4, seed=0)
    actor = build_actor(MODEL, None, env.ontology)
    critic = build_critic({"share_trunk": share, "hidden": 16}, actor)
    net = policy_net(actor)
    assert (critic.module.trunk is net) == share
    critic(env.reset())[K.STATE_VALUE].sum().backward()
    trunk_grad = net.convs[0].lin.weight.grad
    assert (trunk_grad is not None and bool(trunk_grad.abs().sum() > 0)) == share  # the value loss trains a shared trunk


def test_critic_value_depends_on_the_remaining_poses_and_the_target():
    torch.manual_seed(0)
    env = SemanticMapEnv(batch_size=2, seed=0)
    critic = build_critic({"share_trunk": False, "hidden": 16}, build_actor(MODEL, None, env.ontology))
    td = env.reset()
    v = critic(td.clone())[K.STATE_VALUE]
    fewer = td.clone()
    fewer[K.ACTION_MASK] = fewer[K.ACTION_MASK] & (torch.arange(fewer[K.ACTION_MASK].shape[-1]) < 50)
    other = td.clone()
    other[K.TARGET] = td[K.TARGET].flip(0) if bool(td[K.TARGET][0] != td[K.TARGET][1]) else td[K.TARGET] + 1
    assert not torch.allclose(critic(fewer)[K.STATE_VALUE], v)
    assert not torch.allclose(critic(other)[K.STATE_VALUE], v)


def test_episode_tracker_counts_episodes_across_batches():
    def batch(done, reward):
        return TensorDict({"next": {"done": torch.tensor(done)[..., None], "reward": torch.tensor(reward)[..., None]}},
                          batch_size=[len(done), len(done[0])])

    tracker = EpisodeTracker(2)
    # row 0: an episode of 4 steps found at its last; row 1: one of 1 step, failed, then one still running
    first = tracker.update(batch([[False, False], [True, False]], [[0.0, 0.0], [0.0, 0.0]]))
    second = tracker.update(batch([[False, True], [False, False]], [[0.0, 1.0], [0.0, 0.0]]))
    assert first == {"episodes": 1, "successes": 0, "step_sum": 0, "return_sum": 0.0}
    assert second == {"episodes": 1, "successes": 1, "step_sum": 4, "return_sum": 1.0}


def test_critic_reads_shared_maps_in_place_with_the_values_of_per_row_maps():
    torch.manual_seed(0)
    env = SemanticMapEnv(batch_size=6, env_id=[0, 1], seed=0)  # rows alternate between two maps
    critic = build_critic({"share_trunk": False, "hidden": 16}, build_actor(MODEL, None, env.ontology))
    td = env.reset()
    shared = critic(td.clone())[K.STATE_VALUE]
    critic.module.max_shared_maps = 0  # every row on its own
    assert torch.allclose(critic(td.clone())[K.STATE_VALUE], shared, atol=1e-5)


@pytest.mark.parametrize("model", [MODEL, {"name": "pyg"}])
@pytest.mark.parametrize("max_shared_maps", [8, 0])
def test_critic_groups_the_maps_once_per_forward(monkeypatch, model, max_shared_maps):
    from keys_rl.nn import critic as critic_module, fast_gcn, shared_maps

    calls, compared = [], []

    def counting(map_id, *maps):
        calls.append((maps[0].shape[0], map_id is not None))
        return shared_maps.map_groups(map_id, *maps)

    def comparing(*maps):
        compared.append(maps[0].shape[0])
        return shared_maps.layout_groups(*maps)

    for module in (critic_module, fast_gcn):
        monkeypatch.setattr(module, "map_groups", counting)
    monkeypatch.setattr(shared_maps, "layout_groups", comparing)
    env = SemanticMapEnv(batch_size=6, env_id=[0, 1], seed=0)  # two maps: grouped, then shared or copied per row
    critic = build_critic({"share_trunk": False, "hidden": 16}, build_actor(model, None, env.ontology))
    critic.module.max_shared_maps = max_shared_maps
    critic(env.reset())
    assert calls == [(6, True)]  # the critic's own grouping of the six rows, by the env's map ids, and no second one
    assert compared == []  # the ids said it: no map was compared


#: a short run that writes a snapshot every 100 episodes (a batch of 32 rows x 5 steps finishes ~30-60)
RESUME_OVERRIDES = ["algo.frames_per_batch=160", "algo.minibatch_size=64", "train.episodes=600",
                    "train.snapshot_every=100", "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false",
                    "log.logger=none"]


class Interrupted(Exception):
    pass


def _weights(run_dir):
    policy = torch.load(Path(run_dir) / "policy.pt", weights_only=True)["state_dict"]
    critic = torch.load(Path(run_dir) / "critic.pt", weights_only=True)["state_dict"]
    return {**{f"actor.{k}": v for k, v in policy.items()}, **{f"critic.{k}": v for k, v in critic.items()}}


@pytest.mark.parametrize("extra", [["algo=ppo", "algo.epochs=2"],
                                   ["algo=a2c", "env.start_pose=random", "env.travel_cost=0.05"]],
                         ids=["ppo", "a2c-random-start"])
def test_interrupted_mid_run_resumes_to_the_uninterrupted_weights(tmp_path, monkeypatch, extra):
    """Killed (an exception) after its second snapshot, with episodes running, and resumed: the same run."""
    from keys_rl.algos import actor_critic

    overrides = [*RESUME_OVERRIDES, *extra]
    full = train_module().train(tiny_cfg(tmp_path / "full", *overrides))
    real, written = actor_critic._snapshot, []

    def snapshot_then_die(run_dir, parts, loop, curve):  # killed after its second snapshot, mid-episode
        real(run_dir, parts, loop, curve)
        written.append(loop["done_eps"])
        if len(written) == 2:
            raise Interrupted

    monkeypatch.setattr(actor_critic, "_snapshot", snapshot_then_die)
    with pytest.raises(Interrupted):
        train_module().train(tiny_cfg(tmp_path / "killed", *overrides))
    monkeypatch.setattr(actor_critic, "_snapshot", real)
    assert not (tmp_path / "killed" / "policy.pt").exists()
    snap = torch.load(tmp_path / "killed" / "resume.pt", weights_only=True)
    assert bool(snap["extra"]["tracker"]["steps"].any()), "no episode was running at the snapshot: a weak test"
    resumed = train_module().train(tiny_cfg(tmp_path / "killed", *overrides, "resume=true"))
    assert resumed["training"]["resumed_at"] == written[1] > 0
    for key in ("episodes", "frames", "updates"):
        assert resumed["training"][key] == full["training"][key], key
    assert resumed["curve"] == full["curve"]  # the window carried over: the same logged points
    reference, got = _weights(tmp_path / "full"), _weights(tmp_path / "killed")
    assert got.keys() == reference.keys()
    for key in reference:
        assert torch.equal(got[key], reference[key]), key
