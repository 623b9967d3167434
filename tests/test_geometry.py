"""Geometry on the pose graph: geodesic distances against hand-computed values and Floyd–Warshall, the junction
graph of large maps against Dijkstra, chain coordinates, visibility edges."""

import math
import random
from pathlib import Path

import pytest
import torch

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.envs import chain_coordinates, landmark_edges, pose_distances, poses_seeing, shortest_path_to_any
from keys_rl.envs.geometry import adjacency, dijkstra
from keys_rl.envs.segments import SegmentDistances
from keys_rl.world import load_map, Ontology, WorldConfig, environment
from test_path_length import chain_map

INF = math.inf
APARTMENT = Path(__file__).resolve().parent.parent / "examples" / "apartment.json"


def hand_map(lengths=True):
    """Poses a..f. a-b 1, b-c 2, a-c 5, c-d 1.5, b-d 10; e-f 0.5 is a separate component.

    Landmark "sofa" is seen from a and e: a visibility link, not a path between them.
    """
    edges = [("a", "b", 1.0), ("b", "c", 2.0), ("a", "c", 5.0), ("c", "d", 1.5), ("b", "d", 10.0), ("e", "f", 0.5)]
    return {
        "format": "keys_rl.map",
        "version": 1,
        "poses": [{"id": p} for p in "abcdef"],
        "landmarks": [{"id": "sofa", "class": "sofa"}],
        "edges": [{"source": s, "target": t, **({"length": w} if lengths else {})} for s, t, w in edges],
        "visibility": [{"landmark": "sofa", "pose": "a"}, {"landmark": "sofa", "pose": "e"}],
    }


def test_weighted_distances_on_hand_built_graph():
    m = load_map(hand_map(), "paper")
    assert pose_distances(m, m.pose_index("a")).tolist() == [0.0, 1.0, 3.0, 4.5, INF, INF]
    assert pose_distances(m, m.pose_index("d")).tolist() == [4.5, 3.5, 1.5, 0.0, INF, INF]
    assert pose_distances(m, m.pose_index("e")).tolist() == [INF, INF, INF, INF, 0.0, 0.5]
    assert pose_distances(m, 0).dtype == torch.float32


def test_hop_distances_without_lengths():
    m = load_map(hand_map(lengths=False), "paper")
    assert m.edge_lengths is None
    assert pose_distances(m, 0).tolist() == [0.0, 1.0, 1.0, 2.0, INF, INF]
    assert pose_distances(m, 3).tolist() == [2.0, 1.0, 1.0, 0.0, INF, INF]


def test_lengths_from_positions():
    data = {
        "format": "keys_rl.map",
        "version": 1,
        "poses": [{"id": 0, "position": [0, 0, 0]}, {"id": 1, "position": [3, 0, 0]}, {"id": 2, "position": [3, 4, 0]}],
        "edges": [{"source": 0, "target": 1}, {"source": 1, "target": 2}],
    }
    assert pose_distances(load_map(data, "paper"), 0).tolist() == [0.0, 3.0, 7.0]
    data["edges"].append({"source": 2, "target": 0})
    assert pose_distances(load_map(data, "paper"), 0).tolist() == [0.0, 3.0, 5.0]


def test_layout_distances_match_map_and_batch():
    m = load_map(hand_map(), "paper")
    td = m.to_layout(world_capacity=(12, 20))
    d = pose_distances(td, 0)
    assert d.shape == (1, 12)
    assert torch.equal(d[0, :6], pose_distances(m, 0)) and torch.isinf(d[0, 6:]).all()  # landmark, padding
    two = torch.cat([td, td])
    d2 = pose_distances(two, torch.tensor([0, 4]))
    assert d2.shape == (2, 12)
    assert d2[0, :6].tolist() == [0.0, 1.0, 3.0, 4.5, INF, INF]
    assert d2[1, :6].tolist() == [INF, INF, INF, INF, 0.0, 0.5]
    assert torch.equal(pose_distances(td[0], 3), pose_distances(m, 3).new_full((12,), INF).index_copy(
        0, torch.arange(6), pose_distances(m, 3)))  # unbatched layout -> [N]
    hops = td.exclude(K.EDGE_LENGTH)  # no edge_length entry: hops
    assert pose_distances(hops, 0)[0, :6].tolist() == [0.0, 1.0, 1.0, 2.0, INF, INF]


def test_generator_chain_is_hop_distance():
    layouts, _ = environment(0, WorldConfig(), Ontology.load("paper"))
    d = pose_distances(layouts, 0)
    assert torch.equal(d[0, :1000], torch.arange(1000, dtype=torch.float32))
    assert torch.isinf(d[0, 1000:]).all()  # landmark slots are never reached
    assert pose_distances(layouts, 500)[0, [0, 499, 500, 999]].tolist() == [500.0, 1.0, 0.0, 499.0]


def test_dijkstra_matches_floyd_warshall():
    rng = random.Random(0)
    n = 30
    pairs = sorted({tuple(sorted(rng.sample(range(n), 2))) for _ in range(60)})
    lengths = [round(rng.uniform(0.1, 5.0), 3) for _ in pairs]
    data = {"format": "keys_rl.map", "version": 1, "poses": [{"id": i} for i in range(n)],
            "edges": [{"source": a, "target": b, "length": w} for (a, b), w in zip(pairs, lengths)]}
    m = load_map(data, "paper")
    ref = torch.full((n, n), INF, dtype=torch.float64)
    ref.fill_diagonal_(0.0)
    for (a, b), w in zip(pairs, lengths):
        ref[a, b] = ref[b, a] = min(ref[a, b], w)
    for k in range(n):
        ref = torch.minimum(ref, ref[:, k:k + 1] + ref[k:k + 1, :])
    got = torch.stack([pose_distances(m, s) for s in range(n)]).double()
    assert torch.equal(torch.isinf(got), torch.isinf(ref))
    finite = torch.isfinite(ref)
    assert torch.allclose(got[finite], ref[finite], rtol=1e-6)


def _random_graph(rng):
    """Chains with shortcuts, rings (also of 2 poses: parallel edges), random graphs; non-pose slots, self-loops,
    zero lengths, hops."""
    N = rng.randint(1, 40)
    pose = [rng.random() < 0.85 for _ in range(N)]
    P = [i for i in range(N) if pose[i]] or [0]
    pose[P[0]] = True
    kind, edges = rng.choice(["chain", "ring", "random", "rings"]), []
    if kind in ("chain", "ring"):
        edges = [(P[i], P[i + 1]) for i in range(len(P) - 1)] + ([(P[-1], P[0])] if kind == "ring" else [])
        edges += [tuple(rng.sample(P, 2)) for _ in range(rng.randint(0, 3)) if len(P) > 1]
    elif kind == "rings":
        k = 0
        while k < len(P):
            r = P[k:k + rng.randint(1, 6)]
            k += len(r)
            edges += [(r[i], r[(i + 1) % len(r)]) for i in range(len(r))] if len(r) > 1 else []
    else:
        edges = [tuple(rng.sample(P, 2)) for _ in range(rng.randint(0, 2 * len(P))) if len(P) > 1]
    edges += [(P[0], P[0])] if rng.random() < 0.2 else []
    hops = rng.random() < 0.3
    weight = None if hops else [rng.choice([0.0, round(rng.uniform(0.1, 3.0), 3)]) for _ in edges]
    return pose, edges, weight


@pytest.mark.parametrize("seed", range(4))
def test_segment_distances_equal_dijkstra_on_random_graphs(seed):
    """The junction graph gives Dijkstra's distances from every pose (and between pairs), on 50 random graphs."""
    rng = random.Random(seed)
    for _ in range(50):
        pose, edges, weight = _random_graph(rng)
        src, dst = (torch.tensor([e[i] for e in edges], dtype=torch.long) for i in (0, 1))
        g = SegmentDistances(torch.tensor(pose), src, dst, None if weight is None else torch.tensor(weight))
        loops = [k for k, (a, b) in enumerate(edges) if a == b]
        adj = adjacency(len(pose), *([e[i] for k, e in enumerate(edges) if k not in loops] for i in (0, 1)),
                        None if weight is None else [w for k, w in enumerate(weight) if k not in loops])
        sources = [i for i, p in enumerate(pose) if p]
        got = g.from_sources(torch.tensor(sources))
        ref = torch.tensor([[d if pose[v] else INF for v, d in enumerate(dijkstra(adj, s))] for s in sources])
        assert torch.equal(torch.isinf(got), torch.isinf(ref))
        assert torch.allclose(got[torch.isfinite(ref)], ref[torch.isfinite(ref)].float(), atol=1e-5)
        a, b = (torch.tensor([rng.choice(sources) for _ in range(8)]) for _ in range(2))
        assert torch.equal(g.between(a, b), g.from_sources(a).gather(1, b[:, None]).squeeze(1))


def test_segment_distances_of_a_trajectory_with_few_loop_closures_need_few_junctions():
    """A chain of 200 poses with 3 closures: junctions are the poses of degree 3 and the start (pose 199 has degree
    2: it sits inside the ring 120-199); distances from 2 sources run Dijkstra from their segments' ends only."""
    edges = [(i, i + 1) for i in range(199)] + [(10, 150), (40, 90), (120, 199)]
    src, dst = (torch.tensor([e[i] for e in edges]) for i in (0, 1))
    g = SegmentDistances(torch.ones(200, dtype=torch.bool), src, dst)
    assert g.num_junctions == 6 and not g._rows  # 0, 10, 40, 90, 120, 150
    d = g.from_sources(torch.tensor([0, 100]))
    adj = adjacency(200, [e[0] for e in edges], [e[1] for e in edges])
    assert d.tolist() == [dijkstra(adj, 0), dijkstra(adj, 100)] and d[0, 199].item() == 10 + 1 + 30 + 1
    assert len(g._rows) <= 3  # pose 0 is a junction; pose 100 lies between junctions 90 and 120


def test_source_and_length_errors():
    m = load_map(hand_map(), "paper")
    with pytest.raises(KeysRLError, match="source pose index 6 is out of range"):
        pose_distances(m, 6)
    td = m.to_layout()
    with pytest.raises(KeysRLError, match="source node 6 \\(row 0\\) is not a pose node"):
        pose_distances(td, 6)  # node 6 is the landmark
    with pytest.raises(KeysRLError, match="expected an int or the layout batch size"):
        pose_distances(td, torch.tensor([0, 1]))
    bad = td.clone()
    bad[K.EDGE_LENGTH][0, 2] = -1.0
    with pytest.raises(KeysRLError, match="finite and >= 0, found -1.0"):
        pose_distances(bad, 0)


def test_shortest_path_to_any():
    dist = torch.tensor([[0.0, 2.0, 1.0, INF], [0.0, 2.0, 1.0, INF], [3.0, 1.0, 1.0, 0.5]])
    mask = torch.tensor([[False, True, True, True], [False, False, False, True], [False, True, True, False]])
    near = shortest_path_to_any(dist, mask)
    assert near.length.tolist() == [1.0, INF, 1.0]
    assert near.node.tolist() == [2, -1, 1]  # unreachable -> -1; ties -> the first node
    empty = shortest_path_to_any(dist[0], torch.zeros(4, dtype=torch.bool))
    assert empty.length.item() == INF and empty.node.item() == -1
    with pytest.raises(KeysRLError, match="same shape"):
        shortest_path_to_any(dist, mask[0])


def test_apartment_geodesics_follow_doors():
    """From the living room to the office the robot goes through the kitchen (no bedroom-office door)."""
    m = load_map(APARTMENT, "paper")
    d = pose_distances(m, m.pose_index("p00"))
    assert torch.isfinite(d).all()  # connected
    office = torch.tensor([r == "office" for r in m.pose_rooms])
    kitchen = torch.tensor([r == "kitchen" for r in m.pose_rooms])
    assert d[office].min() > d[kitchen].min()
    pos = m.pose_positions.float()
    assert (d >= (pos - pos[0]).norm(dim=1) - 0.02).all()  # never shorter than the straight line


def test_chain_coordinates_detect_chains():
    lay, _ = environment([0, 1], WorldConfig(num_poses=30, landmarks_min=3, landmarks_max=6), Ontology.load("paper"))
    coord, chain = chain_coordinates(lay)
    assert chain.all() and torch.equal(coord[:, :30], torch.arange(30.0).expand(2, 30)) and coord[:, 30:].isnan().all()
    weighted = chain_map([1.0, 2.0, 3.0, 4.0]).to_layout()
    coord, chain = chain_coordinates(weighted, weighted[K.EDGE_LENGTH])
    assert chain.item() and coord[0, :5].tolist() == [0.0, 1.0, 3.0, 6.0, 10.0]
    assert not chain_coordinates(chain_map([1.0] * 4, shortcut=5.0).to_layout())[1].item()
    assert not chain_coordinates(load_map(APARTMENT, "paper").to_layout())[1].item()


def test_landmark_edges_are_the_maps_visibility_and_poses_seeing_follows_them():
    m = load_map(APARTMENT, "paper")
    td = m.to_layout()
    packed = landmark_edges(td)[0]
    keep = packed["lm_edge_mask"]
    got = sorted(zip(packed["lm_src"][keep].tolist(), packed["lm_dst"][keep].tolist()))
    lm, pose = m.visibility
    assert got == sorted(zip((lm + m.num_poses).tolist(), pose.tolist()))  # landmark nodes follow the poses
    fridge = m.num_poses + m.landmark_index("fridge")
    flag = torch.zeros_like(td[K.POSE_MASK])
    flag[0, fridge] = True
    sees = poses_seeing(td.update(landmark_edges(td)), flag)[0]
    assert sees.nonzero().squeeze(-1).tolist() == sorted(pose[lm == m.landmark_index("fridge")].tolist())
    wide = landmark_edges(td, capacity=keep.numel() + 3)
    assert wide["lm_edge_mask"].shape[-1] == keep.numel() + 3 and int(wide["lm_edge_mask"].sum()) == int(keep.sum())
