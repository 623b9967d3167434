"""Property-based check: any valid generator config yields maps that satisfy the spec's invariants."""

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from keys_rl import keys as K
from keys_rl.world import Ontology, WorldConfig, generate_layouts

ONTO = Ontology.load("paper")


@st.composite
def configs(draw):
    lo = draw(st.integers(1, 30))
    return WorldConfig(
        num_poses=draw(st.integers(2, 80)),
        room_stay_prob=draw(st.floats(0.0, 1.0)),
        landmarks_min=lo,
        landmarks_max=draw(st.integers(lo, 40)),
        visibility_prob=draw(st.floats(0.0, 1.0)),
        max_visibility=draw(st.integers(1, 6)),
        edges_per_landmark=6,
    )


@settings(max_examples=60, deadline=None)
@given(cfg=configs(), n=st.integers(1, 4), seed=st.integers(0, 2**31))
def test_generated_maps_satisfy_invariants(cfg, n, seed):
    m = generate_layouts(n, cfg, ONTO, torch.Generator().manual_seed(seed))
    P, N = cfg.num_poses, cfg.num_nodes
    room, cls, nmask, pmask = m["room"], m[K.NODE_CLASS], m[K.NODE_MASK], m[K.POSE_MASK]
    count = (nmask & ~pmask).sum(1)
    assert ((count >= cfg.landmarks_min) & (count <= cfg.landmarks_max)).all()
    assert (room >= 0).all() and (room < len(ONTO.rooms)).all()
    table, counts = ONTO.room_table
    for b in range(n):
        e = m[K.EDGE_INDEX][b][:, m[K.EDGE_MASK][b]]
        assert (e >= 0).all() and (e < N).all()
        chain, vis = e[:, : P - 1], e[:, P - 1 :]
        assert torch.equal(chain[1] - chain[0], torch.ones(P - 1, dtype=torch.long))
        lm, pose = vis
        assert nmask[b, lm].all() and not pmask[b, lm].any() and pmask[b, pose].all()
        # every mapped landmark is seen from >= 1 and <= max_visibility poses, all in one room run
        seen = torch.bincount(lm, minlength=N)[P:][nmask[b, P:]]
        assert (seen >= 1).all() and (seen <= cfg.max_visibility).all()
        for node in lm.unique().tolist():
            ps = pose[lm == node].sort().values
            assert (ps.diff() == 1).all() and (room[b, ps] == room[b, ps[0]]).all()
            r = int(room[b, ps[0]])
            assert int(cls[b, node]) in table[r, : counts[r]].tolist()
    if cfg.room_stay_prob == 1.0:
        assert (room == room[:, :1]).all()
    if cfg.visibility_prob == 0.0:
        assert int(m[K.EDGE_MASK].sum()) == n * (P - 1) + int(count.sum())
