"""Geometry on the pose graph: geodesic distances against hand-computed values and Floyd–Warshall, chain
coordinates, visibility edges."""

import math
import random
from pathlib import Path

import pytest
import torch

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.envs import chain_coordinates, landmark_edges, pose_distances, poses_seeing, shortest_path_to_any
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
