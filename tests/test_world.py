"""Generator statistics against the spec (paper "Datasets" + DESIGN.md decisions)."""

import math

import pytest
import torch

from keys_rl import keys as K
from keys_rl.errors import ConfigError
from keys_rl.world import Ontology, WorldConfig, environment, generate_layouts, sample_spawn_model

ONTO = Ontology.load("paper")


@pytest.fixture(scope="module")
def maps():
    return generate_layouts(200, WorldConfig(), ONTO, torch.Generator().manual_seed(1))


def landmark_edges(m, b):
    P = m["room"].shape[1]
    e = m[K.EDGE_INDEX][b][:, m[K.EDGE_MASK][b]]
    return e[:, P - 1 :]


def test_shapes_and_masks(maps):
    cfg = WorldConfig()
    assert maps[K.NODE_CLASS].shape == (200, cfg.num_nodes)
    assert maps[K.EDGE_INDEX].shape == (200, 2, cfg.num_edges)
    assert maps[K.POSE_MASK][:, : cfg.num_poses].all() and not maps[K.POSE_MASK][:, cfg.num_poses :].any()
    lm = maps[K.NODE_MASK] & ~maps[K.POSE_MASK]
    assert (maps[K.NODE_CLASS][lm] > 0).all() and (maps[K.NODE_CLASS][~lm] == 0).all()


def test_room_chain_statistics(maps):
    room = maps["room"]
    stay = (room[:, 1:] == room[:, :-1]).float().mean().item()
    n = room[:, 1:].numel()
    assert abs(stay - 0.95) < 4 * math.sqrt(0.95 * 0.05 / n)
    # after a change, the new room is uniform over the other three
    changed = room[:, 1:] != room[:, :-1]
    delta = ((room[:, 1:] - room[:, :-1]) % 4)[changed]
    freq = torch.bincount(delta, minlength=4)[1:].float() / delta.numel()
    assert (freq - 1 / 3).abs().max() < 0.03
    # first pose uniform over rooms
    assert set(room[:, 0].tolist()) == {0, 1, 2, 3}


def test_landmark_counts_uniform():
    cfg = WorldConfig(num_poses=50)
    m = generate_layouts(4000, cfg, ONTO, torch.Generator().manual_seed(2))
    count = (m[K.NODE_MASK] & ~m[K.POSE_MASK]).sum(1).float()
    assert count.min() >= 100 and count.max() <= 500
    assert abs(count.mean().item() - 300) < 4 * (401 / math.sqrt(12)) / math.sqrt(4000)
    assert abs(count.std().item() - math.sqrt((401**2 - 1) / 12)) < 8


def test_landmark_class_from_anchor_room_and_visibility_within_room(maps):
    table, counts = ONTO.room_table
    for b in range(20):
        room = maps["room"][b]
        lm, pose = landmark_edges(maps, b)
        cls = maps[K.NODE_CLASS][b][lm]
        allowed = [set(table[r, : counts[r]].tolist()) for r in range(4)]
        assert all(c in allowed[r] for c, r in zip(cls.tolist(), room[pose].tolist()))
        # every landmark is seen by a run of consecutive poses of one room
        for node in lm.unique().tolist()[:50]:
            ps = pose[lm == node].sort().values
            assert (ps.diff() == 1).all() and (room[ps] == room[ps[0]]).all()


def test_visibility_extension_is_geometric(maps):
    """Away from room ends, P(seen by >= k extra poses) = 0.5 ** k."""
    extra, room_left = [], []
    for b in range(200):
        lm, pose = landmark_edges(maps, b)
        room = maps["room"][b]
        n_seen = torch.bincount(lm - lm.min(), minlength=1)
        first = torch.full((int(lm.max() - lm.min()) + 1,), 10**9).scatter_reduce(0, lm - lm.min(), pose, "amin")
        ok = n_seen > 0
        first, n_seen = first[ok], n_seen[ok]
        # poses left in the anchor's room run
        same = torch.ones(len(room) + 1, dtype=torch.long)
        for i in range(len(room) - 2, -1, -1):
            same[i] = same[i + 1] + 1 if room[i + 1] == room[i] else 1
        extra.append(n_seen - 1)
        room_left.append(same[first] - 1)
    extra, left = torch.cat(extra), torch.cat(room_left)
    far = left >= 6
    for k in (1, 2, 3):
        p = (extra[far] >= k).float().mean().item()
        assert abs(p - 0.5**k) < 0.03, (k, p)
    assert (extra <= left).all()  # never crosses into the next room


def test_spawn_model_only_on_allowed_pairs():
    cfg = WorldConfig()
    P = sample_spawn_model(cfg, ONTO, torch.Generator().manual_seed(0))
    allowed = ONTO.allowed
    assert (P[~allowed] == 0).all()
    vals = P[allowed]
    assert vals.min() >= 0.1 and vals.max() <= 0.9 and abs(vals.mean().item() - 0.5) < 0.06


def test_environment_ids_are_fixed_and_distinct():
    cfg = WorldConfig()
    (a, pa), (b, pb) = environment([7, 8], cfg, ONTO), environment(7, cfg, ONTO)
    assert torch.equal(a[0][K.NODE_CLASS], b[0][K.NODE_CLASS]) and torch.equal(pa[0], pb[0])
    assert not torch.equal(a[0][K.NODE_CLASS], a[1][K.NODE_CLASS]) and not torch.equal(pa[0], pa[1])
    # golden fingerprint: environment 7 must be the same house on every machine and release
    assert int(b[0][K.NODE_CLASS].sum()) == GOLDEN_ENV7_CLASS_SUM
    assert int(b[0][K.EDGE_MASK].sum()) == GOLDEN_ENV7_EDGES


GOLDEN_ENV7_CLASS_SUM = 1734
GOLDEN_ENV7_EDGES = 1337


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(num_poses=0), "num_poses"),
        (dict(landmarks_min=10, landmarks_max=5), "landmarks_min"),
        (dict(room_stay_prob=1.5), "room_stay_prob"),
        (dict(spawn_low=-0.1), "spawn_low"),
        (dict(spawn_low=0.9, spawn_high=0.1), "spawn_low"),
    ],
)
def test_bad_world_config(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        WorldConfig(**kwargs)


def test_unknown_world_field_suggests_name():
    with pytest.raises(ConfigError, match="num_poses"):
        WorldConfig.from_config({"num_pose": 10})
