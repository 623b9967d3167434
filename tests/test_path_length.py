"""Path length in the env (start pose, travel cost, per-step distance) and SPL in the evaluation."""

import json
import math
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import check_env_specs

from keys_rl import SemanticMapEnv, keys as K
from conftest import run_evaluate_cli

from keys_rl.baselines import make_baseline
from keys_rl.envs import make_env, pose_distances
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.evaluate import evaluate
from keys_rl.evaluate.episodes import run_episodes, spl_terms, summarize
from keys_rl.world import load_map, Ontology
from keys_rl.world.maps.synthetic import slam_map

ROOT = Path(__file__).resolve().parent.parent
APARTMENT = ROOT / "examples" / "apartment.json"
PATH_FIELDS = ("path_length", "path_length_std", "path_length_success", "shortest_path_length", "spl", "spl_std")


def chain_map(lengths=None, shortcut=None):
    """Poses p0 - p1 - p2 - p3 - p4 (a chain); the only furniture, a sofa, is seen from p4 alone.

    Every target that a sofa can hold (keys, remote, pillow, ...) is then found at p4 only.
    ``shortcut``: an extra edge p0 - p4 of that length (the map is no chain any more).
    """
    edges = [{"source": f"p{i}", "target": f"p{i + 1}", **({"length": lengths[i]} if lengths else {})} for i in range(4)]
    if shortcut is not None:
        edges.append({"source": "p0", "target": "p4", "length": shortcut})
    return load_map({
        "format": "keys_rl.map", "version": 1,
        "poses": [{"id": f"p{i}"} for i in range(5)],
        "landmarks": [{"id": "sofa", "class": "sofa"}],
        "edges": edges,
        "visibility": [{"landmark": "sofa", "pose": "p4"}],
    }, "paper")


def chain_env(m, **kw):
    kw.setdefault("batch_size", 6)
    return SemanticMapEnv(layouts=m.to_layout(), start_pose=0, track_path=True, privileged=True, **kw)


@pytest.mark.parametrize("lengths, shortcut, best", [(None, None, 4.0), ([1.0, 2.0, 3.0, 4.0], None, 10.0),
                                                     ([1.0, 2.0, 3.0, 4.0], 5.0, 5.0)])
def test_oracle_spl_is_one_on_a_chain(lengths, shortcut, best):
    """Start p0, target seen only from p4: l = d(p0, p4); the oracle walks straight there, SPL = 1."""
    env = chain_env(chain_map(lengths, shortcut), seed=0)
    assert bool(env._lengths.chain[0]) == (shortcut is None)  # the shortcut makes it a general graph
    r = run_episodes(env, make_baseline("oracle"), 12, progress=False)
    assert r["success"].all() and (r["steps"] == 1).all()
    assert torch.allclose(r["shortest_path_length"], torch.full((12,), best))
    assert torch.allclose(r["path_length"], torch.full((12,), best))
    m = summarize(r, env.ontology, "oracle", "train")
    assert m["spl"] == pytest.approx(1.0) and m["path_length"] == pytest.approx(best)
    assert all(c["spl"] == pytest.approx(1.0) for c in m["per_class"].values())
    # a random walk on the same chain finds p4 later and travels further: SPL < 1
    rnd = summarize(run_episodes(chain_env(chain_map(lengths, shortcut), seed=0), make_baseline("random"), 60,
                                 progress=False), env.ontology, "random", "train")
    assert rnd["success_rate"] == 1.0 and rnd["spl"] < 0.9 and rnd["path_length"] > best


def test_spl_terms_hand_computed():
    onto = Ontology.load("paper")
    keys = onto.class_id("keys")
    r = {"success": torch.tensor([True, True, False, True]), "steps": torch.tensor([2, 1, 10, 1]),
         "target": torch.full((4,), keys), "env_id": torch.zeros(4, dtype=torch.long),
         "path_length": torch.tensor([6.0, 3.0, 40.0, 0.0]), "shortest_path_length": torch.tensor([3.0, 3.0, 2.0, 0.0])}
    m = summarize(r, onto, "x", "train")
    assert m["spl"] == pytest.approx((0.5 + 1.0 + 0.0 + 1.0) / 4)  # l = p = 0 counts as a straight path
    assert m["path_length"] == pytest.approx(49 / 4) and m["path_length_success"] == pytest.approx(3.0)
    assert m["shortest_path_length"] == pytest.approx(2.0)
    assert spl_terms(torch.tensor([True]), torch.tensor([1.0]), torch.tensor([0.0])).item() == 0.0
    assert math.isnan(spl_terms(torch.tensor([True]), torch.tensor([1.0]), torch.tensor([math.nan])).item())


def test_travel_cost_reward_is_minus_cost_times_distance(tiny_world):
    """reward = success - cost * d(previous pose, goal), with d checked against keys_rl.envs.geometry."""
    cost = 0.25
    plain = SemanticMapEnv(batch_size=5, seed=7, world=tiny_world)
    env = SemanticMapEnv(batch_size=5, seed=7, world=tiny_world, start_pose="random", travel_cost=cost, track_path=True)
    a = plain.rollout(12, make_baseline("random", seed=1), break_when_any_done=False)
    b = env.rollout(12, make_baseline("random", seed=1), break_when_any_done=False)
    assert torch.equal(a[K.ACTION], b[K.ACTION])  # same episodes, same goals
    dist = b["next", K.DISTANCE]
    assert torch.equal(b["next", K.REWARD], a["next", K.REWARD] - cost * dist)
    assert (dist > 0).any() and (b["next", K.REWARD] < 0).any()
    layout = env._layouts[0:1]
    for row in range(5):
        for t in range(12):
            src, dst = int(b[K.CURRENT_POSE][row, t]), int(b[K.ACTION][row, t])
            assert dist[row, t, 0].item() == pose_distances(layout, src)[0, dst].item()
            assert int(b["next", K.CURRENT_POSE][row, t]) == dst


def test_defaults_leave_the_env_unchanged(tiny_world):
    """Explicit default arguments, and path tracking itself, change no existing entry of a rollout."""
    kw = dict(batch_size=6, seed=3, world=tiny_world, privileged=True)
    base = SemanticMapEnv(**kw).rollout(30, make_baseline("oracle", seed=0), break_when_any_done=False)
    same = SemanticMapEnv(**kw, start_pose=None, travel_cost=0.0, track_path=False).rollout(
        30, make_baseline("oracle", seed=0), break_when_any_done=False)
    tracked = SemanticMapEnv(**kw, start_pose="random", track_path=True).rollout(
        30, make_baseline("oracle", seed=0), break_when_any_done=False)
    keys = set(base.keys(True, True))
    assert keys == set(same.keys(True, True))
    assert set(tracked.keys(True, True)) - keys == {K.CURRENT_POSE, K.DISTANCE, ("next", K.CURRENT_POSE),
                                                     ("next", K.DISTANCE)}
    for key in keys:
        assert torch.equal(base[key], same[key]) and torch.equal(base[key], tracked[key]), key
    assert K.DISTANCE not in SemanticMapEnv(**kw).observation_spec.keys()


def test_no_start_pose_first_goal_is_free(tiny_world):
    env = SemanticMapEnv(batch_size=4, seed=0, world=tiny_world, track_path=True)
    td = env.reset()
    assert (td[K.CURRENT_POSE] == -1).all() and (td[K.DISTANCE] == 0).all()
    assert torch.equal(env.optimal_path_length, torch.zeros(4))
    first = env.step(env.rand_action(td))["next"]
    assert (first[K.DISTANCE] == 0).all()
    second = env.step(env.rand_action(first))
    moved = (second[K.ACTION] - first[K.CURRENT_POSE]).abs().float()  # the generator's chain: hops = |i - j|
    assert torch.equal(second["next", K.DISTANCE].squeeze(1), moved)


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("kw", [{"track_path": True}, {"start_pose": "random", "track_path": True, "travel_cost": 0.1},
                                {"start_pose": 5, "track_path": True, "fresh_layouts": True}])
def test_check_env_specs_with_paths(tiny_world, batch, kw):
    check_env_specs(SemanticMapEnv(batch_size=batch, world=tiny_world, **kw))


def test_fixed_start_pose_and_partial_reset(tiny_world):
    env = SemanticMapEnv(batch_size=2, seed=1, world=tiny_world, start_pose=7, track_path=True)
    td = env.reset()
    assert td[K.CURRENT_POSE].tolist() == [7, 7]
    out = env.step(env.rand_action(td))["next"]
    assert out[K.DISTANCE][:, 0].tolist() == (out[K.CURRENT_POSE] - 7).abs().float().tolist()
    out.set("_reset", torch.tensor([[True], [False]]))
    again = env.reset(out)
    assert again[K.CURRENT_POSE].tolist() == [7, int(out[K.CURRENT_POSE][1])]
    assert again[K.DISTANCE][0, 0] == 0 and again[K.DISTANCE][1, 0] == out[K.DISTANCE][1, 0]


def test_random_start_is_uniform_over_poses(tiny_world):
    env = SemanticMapEnv(batch_size=3000, seed=0, world=tiny_world, start_pose="random", track_path=True)
    start = env.reset()[K.CURRENT_POSE]
    assert start.min() >= 0 and start.max() < tiny_world["num_poses"]
    counts = torch.bincount(start, minlength=tiny_world["num_poses"]).float()
    assert counts.min() > 0 and (counts / 3000 - 1 / 60).abs().max() < 0.015


def test_distances_on_a_metric_map_match_the_graph():
    """The apartment (no chain: all-pairs table) against Dijkstra, for moves and for the SPL's l."""
    m = load_map(APARTMENT, "paper")
    env = SemanticMapEnv(batch_size=6, layouts=m.to_layout(), seed=2, start_pose="random", track_path=True)
    assert not env._lengths.chain.any()
    td = env.reset()
    found = env._state["found"][:, : m.num_poses]
    for b in range(6):
        d = pose_distances(m, int(td[K.CURRENT_POSE][b]))
        assert env.optimal_path_length[b].item() == pytest.approx(d[found[b]].min().item(), abs=1e-5)
    for _ in range(3):
        src = td[K.CURRENT_POSE].clone()
        td = env.step(env.rand_action(td))
        ref = [pose_distances(m, int(s))[int(a)].item() for s, a in zip(src, td[K.ACTION])]
        assert td["next", K.DISTANCE].squeeze(1).tolist() == pytest.approx(ref, abs=1e-5)
        td = td["next"]


def test_one_map_for_many_ids_shares_one_graph():
    m = load_map(APARTMENT, "paper")
    env = SemanticMapEnv(batch_size=5, env_id=[3, 4, 5], layouts=m.to_layout(), seed=0, start_pose="random",
                         track_path=True)
    td = env.reset()
    src = td[K.CURRENT_POSE].clone()
    td = env.step(env.rand_action(td))
    assert len(env._lengths._graphs) == 1 and sorted(set(env.current_env_ids.tolist())) == [3, 4, 5]
    ref = [pose_distances(m, int(s))[int(a)].item() for s, a in zip(src, td[K.ACTION])]
    assert td["next", K.DISTANCE].squeeze(1).tolist() == pytest.approx(ref, abs=1e-5)


def test_bad_path_arguments(tiny_world):
    with pytest.raises(ConfigError, match="env.start_pose"):
        SemanticMapEnv(world=tiny_world, start_pose="middle")
    with pytest.raises(ConfigError, match="env.start_pose"):
        SemanticMapEnv(world=tiny_world, start_pose=tiny_world["num_poses"])  # a landmark slot
    with pytest.raises(ConfigError, match="env.travel_cost"):
        SemanticMapEnv(world=tiny_world, travel_cost=-1.0)
    with pytest.raises(KeysRLError, match="path tracking"):
        SemanticMapEnv(world=tiny_world).optimal_path_length
    split = load_map({"format": "keys_rl.map", "version": 1, "poses": [{"id": i} for i in range(4)],
                      "landmarks": [{"id": "s", "class": "sofa"}], "edges": [{"source": 0, "target": 1}],
                      "visibility": [{"landmark": "s", "pose": 3}]}, "paper")
    SemanticMapEnv(layouts=split.to_layout()).reset()  # fine without paths
    with pytest.raises(KeysRLError, match="unreachable"):
        SemanticMapEnv(layouts=split.to_layout(), track_path=True)


@pytest.fixture
def env_cfg(tiny_world):
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    cfg.world = OmegaConf.merge(cfg.world, tiny_world)
    cfg.unseen_ids.count = 5
    return cfg


def test_evaluate_path_keeps_success_and_steps(env_cfg):
    on = {p: evaluate(p, env_cfg, "unseen_env", 60, seed=1, batch_size=30, progress=False, path=True)
          for p in ("random", "oracle")}
    off = evaluate("oracle", env_cfg, "unseen_env", 60, seed=1, batch_size=30, progress=False, path=False)
    assert "spl" not in off and off["success_rate"] == on["oracle"]["success_rate"]
    assert off["steps_to_target"] == on["oracle"]["steps_to_target"]
    assert off["per_class"].keys() == on["oracle"]["per_class"].keys()
    for m in on.values():
        assert all(k in m for k in PATH_FIELDS) and 0.0 <= m["spl"] <= 1.0 and m["start_pose"] == "random"
        assert all(k in c for c in m["per_class"].values() for k in PATH_FIELDS)
        assert all(k in c for c in m["per_env"].values() for k in PATH_FIELDS)
    assert on["oracle"]["spl"] > on["random"]["spl"]
    assert on["oracle"]["path_length"] < on["random"]["path_length"]


def test_successful_paths_are_never_shorter_than_the_shortest(env_cfg):
    env = make_env(env_cfg, "train", batch_size=40, seed=5, privileged=True, start_pose="random", track_path=True)
    r = run_episodes(env, make_baseline("oracle_paper"), 80, progress=False)
    ok = r["success"]
    assert ok.any() and (r["path_length"][ok] >= r["shortest_path_length"][ok] - 1e-4).all()
    assert (r["shortest_path_length"] >= 0).all()


def _cli(*overrides, tmp_path):
    return run_evaluate_cli(*overrides, tmp_path=tmp_path, episodes=30)


def test_cli_metrics_json_has_path_fields(tmp_path):
    proc = _cli("policy=oracle", "eval.path=true", tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert all(k in m and m[k] is not None for k in PATH_FIELDS) and m["config"]["eval"]["path"] is True
    assert all(k in c for c in m["per_class"].values() for k in PATH_FIELDS)
    assert "SPL" in proc.stdout and "path length" in proc.stdout


def test_cli_on_a_map_file(tmp_path):
    proc = _cli("policy=oracle", f"eval.map={APARTMENT}", "eval.path=true", tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["map"] == str(APARTMENT) and m["success_rate"] > 0.9 and 0 < m["spl"] <= 1
    assert m["shortest_path_length"] < m["path_length"] < 100  # metres in a 10 m x 8 m flat


# ---------------------------------------------------------------- large maps (SLAM trajectories with loop closures)
def _networkx(m):
    nx = pytest.importorskip("networkx")
    G = nx.Graph()
    G.add_nodes_from(range(m.num_poses))
    for (a, b), w in zip(m.edges.t().tolist(), m.edge_lengths.tolist()):
        G.add_edge(a, b, weight=w)
    return nx, G


class _Recorder:
    """A random policy (the env's own masked sampler) that records every move and each episode's goal region."""

    def __init__(self, env):
        self.env, self.moves, self.found = env, [], []

    def __call__(self, td):
        if int(td[K.GOAL_COUNT].max()) == 0:  # a new wave: the poses that see a target instance, per row
            self.found.append(self.env._state["found"].clone())
            self.moves.append([])
        td = self.env.rand_action(td)
        self.moves[-1].append((td[K.CURRENT_POSE].clone(), td[K.ACTION].clone()))
        return td


def test_path_metrics_on_a_slam_map_equal_networkx():
    """Every move's length, every shortest path l and the SPL of a random policy on a 400-pose trajectory with 12
    loop closures (no chain: the junction graph) equal networkx's Dijkstra, an independent reference."""
    m = load_map(slam_map(400, 12, seed=3), "paper")
    nx, G = _networkx(m)
    env = SemanticMapEnv(batch_size=40, layouts=m.to_layout(), seed=1, start_pose="random", track_path=True)
    assert not env._lengths.chain.any() and env._lengths._graphs[0].num_junctions <= 2 * 12 + 2
    rec = _Recorder(env)
    r = run_episodes(env, rec, 80, progress=False, sub_batch=False)
    d = dict(nx.all_pairs_dijkstra_path_length(G))
    path, shortest = torch.zeros(80, dtype=torch.float64), torch.zeros(80, dtype=torch.float64)
    for w, (moves, found) in enumerate(zip(rec.moves, rec.found)):
        start = moves[0][0]
        for b in range(40):
            i = 40 * w + b
            goals = found[b, : m.num_poses].nonzero().squeeze(-1).tolist()
            shortest[i] = min(d[int(start[b])][g] for g in goals)
            steps = int(r["steps"][i])
            path[i] = sum(d[int(pos[b])][int(act[b])] for pos, act in moves[:steps])
    assert torch.allclose(r["shortest_path_length"].double(), shortest, atol=1e-3)
    assert torch.allclose(r["path_length"].double(), path, atol=1e-3)
    ok = r["success"].double()
    spl = (ok * shortest / torch.maximum(path, shortest).clamp_min(1e-12)).mean().item()
    assert summarize(r, env.ontology, "random", "train")["spl"] == pytest.approx(spl, abs=1e-5)


def test_evaluate_a_5000_pose_slam_map_with_path_metrics():
    """5,000 poses and 51 loop closures: an all-pairs table (Floyd-Warshall, P^3) took minutes; the junction graph
    has about a hundred nodes (benchmarks/large_maps.py times it). Sampled moves match networkx."""
    m = load_map(slam_map(5000, 51, seed=0), "paper")
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    out = evaluate("oracle", cfg, "train", 50, seed=0, batch_size=50, progress=False, path=True, map=m)
    assert out["success_rate"] == 1.0 and 0.0 < out["spl"] <= 1.0
    assert 0.0 < out["shortest_path_length"] <= out["path_length"] < 200.0  # metres in a 16 m x 12 m house
    nx, G = _networkx(m)
    env = SemanticMapEnv(batch_size=8, layouts=m.to_layout(), seed=0, start_pose="random", track_path=True)
    td = env.reset()
    src = td[K.CURRENT_POSE].clone()
    td = env.step(env.rand_action(td))
    ref = [nx.dijkstra_path_length(G, int(s), int(a)) for s, a in zip(src, td[K.ACTION])]
    assert td["next", K.DISTANCE].squeeze(1).tolist() == pytest.approx(ref, abs=1e-3)
