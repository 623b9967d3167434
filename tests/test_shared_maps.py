"""Tests of keys_rl.nn.shared_maps: layout_groups finds exactly the rows of a batch that hold the same map,
with integer arithmetic only (the same groups on every CPU), and FastGCNPolicyNet propagates each distinct
map of a batch once (stacks, multi-env batches, evaluation on held-out layouts)."""

import pytest
import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.objectives.value import GAE

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.envs import AgentStackEnv, make_env
from keys_rl.evaluate import evaluate
from keys_rl.nn import (FastGCNPolicyNet, GCNPolicyNet, StackedPolicyNet, build_net, layout_groups, make_actor,
                        shared_maps)

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels

ROWS = (0, 1, 0, 2, 1, 0)  # a batch repeating three distinct maps: row b holds map ROWS[b]
SMALL_NET = {"gcn_channels": [8], "mlp_channels": [8]}


def mixed_batch(tiny_world, rows=ROWS):
    """A batch whose rows repeat three distinct maps (rows index the maps)."""
    env = SemanticMapEnv(batch_size=3, seed=0, world=tiny_world, fresh_layouts=True)
    td = env.reset()
    return td[torch.tensor(rows)]


def obs(td):
    return td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK]


def same_partition(inverse, labels) -> bool:
    labels = torch.as_tensor(labels)
    return torch.equal(inverse[None] == inverse[:, None], labels[None] == labels[:, None])


def test_layout_groups_finds_exactly_the_repeated_maps(tiny_world):
    td = mixed_batch(tiny_world)
    first, inverse = layout_groups(*obs(td))
    assert first.tolist() == [0, 1, 3]  # the first row of each map, in row order
    for t in obs(td):
        assert torch.equal(t[first][inverse], t)
    assert same_partition(inverse, ROWS)  # rows in the same group are the rows built from the same map
    fixed = td[torch.tensor([1, 1, 1, 1])]
    first, inverse = layout_groups(*obs(fixed))
    assert first.tolist() == [0] and inverse.tolist() == [0, 0, 0, 0]
    assert layout_groups(*obs(td[torch.tensor([0, 1, 3])])) is None  # all distinct
    assert layout_groups(*obs(td[:1])) is None
    # one differing padding-free entry is enough to separate two rows
    nc, ei, em = (t.clone() for t in obs(fixed))
    nc[2, 0] += 1
    first, inverse = layout_groups(nc, ei, em)
    assert first.tolist() == [0, 2] and inverse.tolist() == [0, 0, 1, 0]


@pytest.mark.parametrize("bit", [0, 7, 8, 12])
def test_one_edge_mask_entry_separates_two_maps(bit):
    """Bool masks are hashed as packed bytes: a single flipped entry anywhere (padding byte included) counts."""
    nc, ei = torch.zeros(3, 4, dtype=torch.long), torch.zeros(3, 2, 13, dtype=torch.long)
    em = torch.zeros(3, 13, dtype=torch.bool)
    em[1, bit] = True
    first, inverse = layout_groups(nc, ei, em)
    assert first.tolist() == [0, 1] and inverse.tolist() == [0, 1, 0]


def test_hash_collisions_never_merge_different_maps(tiny_world, monkeypatch):
    """Every row in one hash bucket: the groups are still exactly the equal maps (no sharing lost either)."""
    td = mixed_batch(tiny_world)
    monkeypatch.setattr(shared_maps, "_row_hash", lambda parts: torch.zeros(parts[0].shape[0], dtype=torch.long))
    first, inverse = layout_groups(*obs(td))
    assert first.tolist() == [0, 1, 3] and same_partition(inverse, ROWS)
    for t in obs(td):
        assert torch.equal(t[first][inverse], t)
    assert layout_groups(*obs(td[torch.tensor([0, 1, 3])])) is None  # all distinct, one bucket


#: the ops a hash could add floats with: patched below to add in another order
_SUMMING_OPS = {torch.Tensor: ("__matmul__", "matmul", "mv", "mm", "bmm", "dot", "sum"),
                torch: ("matmul", "mv", "mm", "bmm", "dot", "sum", "einsum", "addmm", "addmv")}


def _other_summation_order(op):
    """``op`` as a BLAS that adds in another order would compute it: float results of odd rows 1 ulp off."""
    def wrapped(*args, **kwargs):
        out = op(*args, **kwargs)
        if not out.is_floating_point() or out.ndim == 0:
            return out
        odd = (torch.arange(out.shape[0]) % 2).reshape(-1, *([1] * (out.ndim - 1))).to(torch.bool)
        return torch.where(odd, torch.nextafter(out, torch.full_like(out, float("inf"))), out)
    return wrapped


def test_grouping_does_not_depend_on_float_summation_order(tiny_world, monkeypatch):
    """Identical maps are grouped even where float sums of identical rows differ (MKL on AMD CPUs did that):
    a hash that summed floats with any of :data:`_SUMMING_OPS` would split the rows of a map here."""
    td = mixed_batch(tiny_world)
    expected = layout_groups(*obs(td))
    for owner, names in _SUMMING_OPS.items():
        for name in names:
            monkeypatch.setattr(owner, name, _other_summation_order(getattr(owner, name)))
    rows = torch.ones(2, 3, dtype=torch.float64)
    assert rows.sum(1).tolist() != [3.0, 3.0] and (rows @ torch.ones(3, dtype=torch.float64))[1] != 3.0  # live
    first, inverse = layout_groups(*obs(td))
    assert torch.equal(first, expected[0]) and torch.equal(inverse, expected[1])
    assert shared_maps._row_hash(tuple(t.reshape(len(ROWS), -1) for t in obs(td))).dtype == torch.int64


def test_layout_groups_refuses_float_maps():
    with pytest.raises(TypeError, match="integer or bool"):
        layout_groups(torch.eye(2), torch.zeros(2, 2, 1, dtype=torch.long), torch.zeros(2, 1, dtype=torch.bool))


# ---------------------------------------------------------------- distinct GCN passes


@pytest.fixture
def propagated(monkeypatch):
    """The number of maps each :meth:`FastGCNPolicyNet._embed` call propagates (a list, one entry per call)."""
    calls = []
    embed = FastGCNPolicyNet._embed

    def counting(self, node_class, *args):
        calls.append(node_class.shape[0])
        return embed(self, node_class, *args)

    monkeypatch.setattr(FastGCNPolicyNet, "_embed", counting)
    return calls


def logits(net, td):
    return net(*obs(td), td[K.TARGET], td[K.ACTION_MASK])


@pytest.mark.parametrize("env_ids, maps", [((5, 5, 5), 1), ((5, 6, 7), 3)])
def test_one_net_on_a_stack_propagates_each_layout_once(tiny_world, vectors, propagated, env_ids, maps):
    stack = AgentStackEnv([SemanticMapEnv(batch_size=4, env_id=i, seed=k, world=tiny_world)
                           for k, i in enumerate(env_ids)])
    logits(build_net(SMALL_NET, vectors), stack.reset())
    assert propagated == [maps]


def test_stacked_nets_each_propagate_their_agents_layout_once(tiny_world, vectors, propagated):
    stack = AgentStackEnv([SemanticMapEnv(batch_size=4, env_id=i, seed=i, world=tiny_world) for i in (5, 6, 7)])
    nets = StackedPolicyNet([build_net(SMALL_NET, vectors) for _ in range(3)], rows=4)
    logits(nets, stack.reset())
    assert propagated == [1, 1, 1]


def test_evaluation_on_held_out_layouts_propagates_each_layout_once(tiny_world, vectors, propagated):
    U = 4
    cfg = OmegaConf.load("conf/env/paper.yaml")
    cfg.world, cfg.unseen_ids.count = tiny_world, U
    logits(build_net(SMALL_NET, vectors), make_env(cfg, "unseen_env", batch_size=3 * U).reset())
    assert propagated == [U]
    propagated.clear()  # the whole protocol: every network pass of an evaluation shares the held-out maps
    evaluate(make_actor(build_net(SMALL_NET, vectors)), cfg, "unseen_env", 3 * U, batch_size=3 * U, progress=False)
    assert propagated and propagated[0] == U and max(propagated) <= U


# ---------------------------------------------------------------- under torch.vmap (TorchRL's value estimators)


def test_vmap_over_stacked_observations_gives_the_loop_s_logits_and_embeddings(tiny_world, vectors):
    td = mixed_batch(tiny_world)  # repeated maps: the loop shares them, vmap takes the plain form
    td[K.DONE][4] = True  # a done row: 0 logits in both forms
    net = build_net(SMALL_NET, vectors)
    args = (*obs(td), td[K.TARGET], td[K.ACTION_MASK], td[K.DONE])
    stacked = [a.view(2, 3, *a.shape[1:]) for a in args]
    loop = torch.stack([net(*(a[k] for a in stacked)) for k in range(2)])
    vmapped = torch.vmap(net)(*stacked)
    torch.testing.assert_close(vmapped, loop, rtol=1e-5, atol=1e-6)
    assert bool((vmapped[1, 1] == 0).all()) and bool((vmapped[~stacked[4]] == 0).all())
    embed = torch.vmap(net.embed)(*stacked[:3])
    torch.testing.assert_close(embed, torch.stack([net.embed(*(a[k] for a in stacked[:3])) for k in range(2)]))
    assert torch.vmap(lambda *m: torch.tensor(layout_groups(*m) is None))(*stacked[:3]).all()


class _LogSumExpValue(torch.nn.Module):
    """A throwaway critic on the policy network: the logsumexp of the allowed nodes' logits."""

    def __init__(self, net):
        super().__init__()
        self.net = net

    def forward(self, node_class, edge_index, edge_mask, target, action_mask):
        logits = self.net(node_class, edge_index, edge_mask, target, action_mask)
        return logits.masked_fill(~action_mask, float("-inf")).logsumexp(-1, keepdim=True)


def test_stock_gae_with_vmap_on_runs_a_critic_on_the_gcn(tiny_world, vectors):
    net = build_net(SMALL_NET, vectors)
    assert isinstance(net, FastGCNPolicyNet) and isinstance(net, GCNPolicyNet)
    value = TensorDictModule(_LogSumExpValue(net), in_keys=[K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET,
                                                           K.ACTION_MASK], out_keys=["state_value"])
    env = SemanticMapEnv(batch_size=2, seed=0, world=tiny_world)
    collector = Collector(env, make_actor(net), frames_per_batch=16, total_frames=16,
                          auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch.shape == (2, 8)
    out = GAE(gamma=0.9, lmbda=0.95, value_network=value)(batch.clone())  # vmap on: TorchRL's default
    loop = GAE(gamma=0.9, lmbda=0.95, value_network=value, deactivate_vmap=True)(batch.clone())
    assert out["advantage"].shape == (2, 8, 1) and bool(out["advantage"].isfinite().all())
    torch.testing.assert_close(out["advantage"], loop["advantage"], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["state_value"], loop["state_value"], rtol=1e-5, atol=1e-5)
