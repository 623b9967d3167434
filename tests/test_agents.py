"""agents=K: a stack of independent agents gives every agent exactly its single run."""

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from test_train import tiny_cfg

from keys_rl import SemanticMapEnv
from keys_rl.envs import AgentStackEnv
from keys_rl.errors import ConfigError
from keys_rl.nn import EpisodeParamsCache, GCNPolicyNet, StackedPolicyNet, WaveUniforms, make_actor
from keys_rl.objectives import ReinforceLoss
from keys_rl.report import find_runs
from keys_rl.envs.rollout import rollout_episodes
from keys_rl.config_keys import config_diff
from keys_rl.train import train
from keys_rl.world import class_vectors

FAST = ["train.episodes=640", "eval.episodes=100", "eval.batch_size=100", "eval.baselines=[oracle]",
        "log.plot=false", "log.logger=none"]
AGENTS = [(3, 0), (4, 1)]  # (seed, env id): different seeds and different environments


def weights(path):
    return torch.load(Path(path), weights_only=True)["state_dict"]


@pytest.fixture(scope="module")
def stack_and_singles(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("agents")
    stack = train(tiny_cfg(tmp / "stack", "agents=2", "agent_seeds=[3,4]", "agent_env_ids=[0,1]",
                           "train.snapshot_every=320", *FAST))
    singles = [train(tiny_cfg(tmp / f"single{k}", f"seed={s}", f"env.id={e}", *FAST)) for k, (s, e) in enumerate(AGENTS)]
    return tmp, stack, singles


def test_agent_k_of_a_stack_is_its_single_run_bit_for_bit(stack_and_singles):
    _, stack, singles = stack_and_singles
    assert len(stack["agents"]) == 2
    for got, want in zip(stack["agents"], singles):
        a, b = weights(got["checkpoint"]), weights(want["checkpoint"])
        assert a.keys() == b.keys()
        assert all(torch.equal(a[n], b[n]) for n in a)
        assert got["curve"] == want["curve"]  # success, steps, return, loss and entropy of every window
        same = lambda a, b: json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)  # noqa: E731 - NaN == NaN
        drop = lambda m: {k: v for k, v in m.items() if k != "policy"}  # noqa: E731 - the checkpoint path
        assert same(drop(got["train"]), drop(want["train"]))
        assert same(got["baselines"], want["baselines"])
        assert not config_diff(got["config"], want["config"])  # the agent records its single run's config
    # the agents really differ (different seeds and environments), so the equality above is not trivial
    a0, a1 = weights(stack["agents"][0]["checkpoint"]), weights(stack["agents"][1]["checkpoint"])
    assert not all(torch.equal(a0[n], a1[n]) for n in a0)


def test_stack_directories_have_the_form_of_single_runs(stack_and_singles):
    tmp, stack, _ = stack_and_singles
    for k, (seed, env_id) in enumerate(AGENTS):
        d = tmp / "stack" / f"agent{k}_env{env_id}_seed{seed}"
        assert (d / "policy.pt").is_file() and (d / "metrics.json").is_file()
        assert (d / ".hydra" / "config.yaml").is_file()
        assert json.loads((d / "metrics.json").read_text())["config"]["seed"] == seed
    runs = find_runs(tmp / "stack")  # the report sees the agents as two complete runs
    assert sorted(r.name for r in runs) == ["agent0_env0_seed3", "agent1_env1_seed4"]
    assert all(r.status == "complete" for r in runs)


def test_finished_agents_are_skipped_and_a_snapshot_resumes_to_the_same_weights(stack_and_singles, capsys):
    tmp, stack, _ = stack_and_singles
    again = train(tiny_cfg(tmp / "stack", "agents=2", "agent_seeds=[3,4]", "agent_env_ids=[0,1]",
                           "train.snapshot_every=320", *FAST))
    assert "skipping" in capsys.readouterr().out
    assert [a["curve"] for a in again["agents"]] == [a["curve"] for a in stack["agents"]]
    # the stack's snapshot (written at episode 320) continues to the uninterrupted weights
    assert (tmp / "stack" / "resume.pt").is_file()
    for k in range(2):
        (Path(stack["agents"][k]["run_dir"]) / "metrics.json").unlink()
    resumed = train(tiny_cfg(tmp / "stack", "agents=2", "agent_seeds=[3,4]", "agent_env_ids=[0,1]",
                             "train.snapshot_every=320", "resume=true", *FAST))
    assert "resumed" in capsys.readouterr().out
    for got, want in zip(resumed["agents"], stack["agents"]):
        assert got["curve"] == want["curve"]


def test_grouped_loss_is_the_sum_of_per_agent_losses():
    world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
    envs = [SemanticMapEnv(batch_size=6, env_id=i, seed=i, world=world) for i in (0, 1)]
    net = GCNPolicyNet(class_vectors(envs[0].ontology.classes))
    actor = make_actor(net)
    parts = [rollout_episodes(e, e.budget, actor) for e in envs]
    T = max(p.shape[1] for p in parts)
    parts = [torch.cat([p, p[:, -1:].expand(6, T - p.shape[1])], 1) if p.shape[1] < T else p for p in parts]
    both = torch.cat([p.exclude(*[k for k in p.keys() if k.startswith("lm_")]) for p in parts])
    kw = dict(gamma=0.5, baseline="batch_mean", entropy_coeff=0.01, episode_static=True)
    grouped = ReinforceLoss(actor, groups=2, **kw)(both)
    single = [ReinforceLoss(actor, **kw)(p) for p in parts]
    total = sum(s["loss_objective"] for s in single)
    torch.testing.assert_close(grouped["loss_objective"], total)
    for key in ("return", "entropy", "baseline"):
        torch.testing.assert_close(grouped[key], torch.stack([s[key] for s in single]))
    torch.testing.assert_close(grouped["group_loss"],
                               torch.stack([s["loss_objective"] + s["loss_entropy"] for s in single]))


def test_stack_parts_refuse_what_they_cannot_do(tmp_path):
    world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
    env = AgentStackEnv([SemanticMapEnv(batch_size=3, env_id=i, seed=i, world=world) for i in (0, 1)])
    td = env.reset()
    assert td.batch_size == torch.Size([6])
    with pytest.raises(NotImplementedError, match="resets all rows at once"):
        env.reset(TensorDict({"_reset": torch.tensor([True, False] * 3)[:, None]}, batch_size=[6]))
    with pytest.raises(ConfigError, match="the same batch size"):
        AgentStackEnv([SemanticMapEnv(batch_size=3, world=world), SemanticMapEnv(batch_size=4, world=world)])
    with pytest.raises(ConfigError, match="plain training env"):
        AgentStackEnv([SemanticMapEnv(batch_size=3, world=world, track_path=True)])
    net = StackedPolicyNet([GCNPolicyNet(class_vectors(env.ontology.classes)) for _ in range(2)], rows=3)
    with pytest.raises(ValueError, match="whole stacked batches"):
        net(td["node_class"][:4], td["edge_index"][:4], td["edge_mask"][:4], td["target"][:4], td["action_mask"][:4])
    uniforms = WaveUniforms(10, [torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)], rows=3)
    uniforms.new_wave()
    first = uniforms(6, torch.float32, "cpu")
    assert first.shape == (6, 1) and not torch.equal(first[:3], first[3:])
    with pytest.raises(ValueError, match="asked for 4 numbers"):
        WaveUniforms(10, uniforms.generators, rows=3)(4, torch.float32, "cpu")
    with pytest.raises(ValueError, match="call new_wave"):
        uniforms(3, torch.float32, "cpu")
    with pytest.raises(ConfigError, match="agent_seeds"):
        train(tiny_cfg(tmp_path, "agents=2", "agent_seeds=[1,2,3]"))
    with pytest.raises(ConfigError, match="different"):
        train(tiny_cfg(tmp_path, "agents=2", "agent_seeds=[1,1]"))


def test_a_stack_large_enough_for_partial_steps_still_matches_its_single_runs(tmp_path, monkeypatch):
    """2 x 128 rows: the stacked env steps only the rows still playing (partial steps), each single run
    (128 rows) steps all of them; the agents still end bit for bit as their single runs."""
    monkeypatch.setattr("keys_rl.envs.partial_step.MAX_SHARE", 1.0)  # steps_partially as soon as one row is done
    calls, real = [], SemanticMapEnv._partial_step
    monkeypatch.setattr(SemanticMapEnv, "_partial_step", lambda self, *a: calls.append(len(self.batch_size)) or
                        real(self, *a))
    fast = ["train.episodes=512", "train.batch_size=128", "eval.env_sets=[]", "eval.baselines=[]",
            "log.plot=false", "log.logger=none"]
    stack = train(tiny_cfg(tmp_path / "stack", "agents=2", "agent_seeds=[3,4]", "agent_env_ids=[0,1]", *fast))
    assert calls  # the stack (256 rows) took partial steps
    n = len(calls)
    for got, (s, e) in zip(stack["agents"], AGENTS):
        want = train(tiny_cfg(tmp_path / f"single_s{s}", f"seed={s}", f"env.id={e}", *fast))
        a, b = weights(got["checkpoint"]), weights(want["checkpoint"])
        assert all(torch.equal(a[k], b[k]) for k in a)
        assert got["curve"] == want["curve"]
    assert len(calls) == n  # the single runs (128 rows) never did


@pytest.mark.parametrize("options", [["compute=fast"], ["compute=fastest"]], ids=["fast", "fastest"])
def test_agents_on_one_environment_share_its_map_and_still_match_their_single_runs(tmp_path, options):
    """The paper_stacked case: every agent on the same env id. The stacked state holds the map once (broadcast
    views, not K copies) and each agent still ends bit for bit as its single run (in both fast modes)."""
    world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
    same = AgentStackEnv([SemanticMapEnv(batch_size=3, env_id=0, seed=s, world=world) for s in (0, 1)])
    same.reset()
    assert same._state["edge_index"].stride(0) == 0 and same._state["node_class"].stride(0) == 0
    assert same._state["visited"].stride(0) != 0  # per-row entries are concatenated
    other = AgentStackEnv([SemanticMapEnv(batch_size=3, env_id=i, seed=0, world=world) for i in (0, 1)])
    other.reset()
    assert other._shared_map_keys == () and other._state["node_class"].stride(0) != 0
    fast = ["train.episodes=384", "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false", "log.logger=none",
            *options]
    stack = train(tiny_cfg(tmp_path / "stack", "agents=2", "agent_seeds=[3,4]", "env.id=0", *fast))
    for got, s in zip(stack["agents"], (3, 4)):
        want = train(tiny_cfg(tmp_path / f"single_s{s}", f"seed={s}", "env.id=0", *fast))
        a, b = weights(got["checkpoint"]), weights(want["checkpoint"])
        assert all(torch.equal(a[k], b[k]) for k in a)
        assert got["curve"] == want["curve"]


@pytest.mark.parametrize("ids, fresh", [((0, 1), False), ((0, 0), False), ((0, 1), True)],
                         ids=["different maps", "one map", "fresh maps"])
def test_every_reset_of_a_stack_gives_each_agent_the_episodes_of_its_own_env(ids, fresh):
    """The members draw their episodes, the stack builds their states once: agent k's rows are, reset after reset,
    what its env alone shows (and hides: the target's objects)."""
    world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
    def make(k):
        return SemanticMapEnv(batch_size=3, env_id=ids[k], seed=10 + k, world=world, fresh_layouts=fresh)

    stack, alone = AgentStackEnv([make(0), make(1)]), [make(0), make(1)]
    for _ in range(3):
        got, want = stack.reset(), [env.reset() for env in alone]
        for k, (td, env) in enumerate(zip(want, alone)):
            rows = slice(3 * k, 3 * k + 3)
            for key in td.keys(True, True):
                value = got.get(key)[rows]
                if key in ("edge_index", "edge_mask") and value.shape != td.get(key).shape:  # padded to the widest map
                    value = value[..., :td.get(key).shape[-1]]
                assert torch.equal(value, td.get(key)), (k, key)
            assert torch.equal(stack._state["found"][rows], env._state["found"]), k


def test_the_stack_rollout_equals_env_rollout():
    """rollout_episodes (TorchRL's manual loop) on a stack is env.rollout's result."""
    world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
    outs = []
    for fast in (True, False):
        env = AgentStackEnv([SemanticMapEnv(batch_size=4, env_id=i, seed=i, world=world) for i in (0, 1)])
        torch.manual_seed(0)
        nets = [GCNPolicyNet(class_vectors(env.ontology.classes)) for _ in range(2)]
        uniforms = WaveUniforms(env.budget, [torch.Generator().manual_seed(k) for k in range(2)], 4)
        policy = EpisodeParamsCache(make_actor(StackedPolicyNet(nets, 4), uniform=uniforms))
        uniforms.new_wave()
        with torch.no_grad():
            outs.append(rollout_episodes(env, env.budget, policy) if fast else
                        env.rollout(env.budget, policy, break_when_all_done=True, auto_reset=True))
    fast, plain = outs
    assert fast.shape == plain.shape and set(fast.keys(True, True)) == set(plain.keys(True, True))
    for key in plain.keys(True, True):
        assert torch.equal(fast.get(key), plain.get(key)), key
