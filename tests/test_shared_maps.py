"""Tests of keys_rl.nn.shared_maps: layout_groups finds exactly the rows of a batch that hold the same map."""

import torch

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.nn import layout_groups


def mixed_batch(tiny_world, rows=(0, 1, 0, 2, 1, 0)):
    """A batch whose rows repeat three distinct maps (rows index the maps)."""
    env = SemanticMapEnv(batch_size=3, seed=0, world=tiny_world, fresh_layouts=True)
    td = env.reset()
    return td[torch.tensor(rows)]


def obs(td):
    return td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK]


def test_layout_groups_finds_exactly_the_repeated_maps(tiny_world):
    td = mixed_batch(tiny_world)
    first, inverse = layout_groups(*obs(td))
    assert first.numel() == 3
    for t in obs(td):
        assert torch.equal(t[first][inverse], t)
    # rows in the same group are the rows built from the same map
    assert torch.equal(inverse[None] == inverse[:, None],
                       torch.tensor([0, 1, 0, 2, 1, 0])[None] == torch.tensor([0, 1, 0, 2, 1, 0])[:, None])
    fixed = td[torch.tensor([1, 1, 1, 1])]
    first, inverse = layout_groups(*obs(fixed))
    assert first.tolist() == [0] and inverse.tolist() == [0, 0, 0, 0]
    assert layout_groups(*obs(td[torch.tensor([0, 1, 3])])) is None  # all distinct
    assert layout_groups(*obs(td[:1])) is None
    # one differing padding-free entry is enough to separate two rows
    nc, ei, em = (t.clone() for t in obs(fixed))
    nc[2, 0] += 1
    first, inverse = layout_groups(nc, ei, em)
    assert first.numel() == 2 and inverse[2] != inverse[0] and len(set(inverse.tolist())) == 2
