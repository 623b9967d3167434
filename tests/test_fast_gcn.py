"""Tests of keys_rl.nn.fast_gcn: FastGCNPolicyNet gives the reference GCNPolicyNet's logits on the allowed nodes
and the same gradients, with every shortcut (shared maps, shared (map, target) pairs, done rows, packed nodes)."""

import pytest
import torch
from test_gcn import tiny_env
from test_shared_maps import mixed_batch, obs

import keys_rl.nn.fast_gcn as fast_gcn
from keys_rl import SemanticMapEnv, keys as K
from keys_rl.nn import POLICY_IN_KEYS, FastGCNPolicyNet, GCNPolicyNet, layout_groups

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def maps_of(kind, tiny_world):
    """Observations of a batch of random small maps: several maps, each repeated ("mixed"), one map as the
    broadcast views of a fixed layout ("fixed"), or every row its own map ("distinct")."""
    if kind == "fixed":
        return SemanticMapEnv(batch_size=6, seed=0, world=tiny_world).reset()
    return mixed_batch(tiny_world, rows=(0, 1, 0, 2, 1, 0, 2, 0) if kind == "mixed" else (0, 1, 2))


@pytest.mark.parametrize("kind", ["mixed", "fixed", "distinct"])
@pytest.mark.parametrize("channels,target_bias,target_blind,dedup_nodes",  # dedup_nodes needs one GCN layer
                         [([64], False, False, False), ([64], True, False, False), ([16, 8], False, False, False),
                          ([64], False, True, False), ([64], False, False, True), ([64], True, False, True),
                          ([64], False, True, True)])
def test_fast_logits_and_gradients_equal_the_reference(tiny_world, vectors, kind, channels, target_bias, target_blind,
                                                       dedup_nodes):
    """On every allowed node of every row not done: the reference forward's logits and, through them, the gradients
    of every parameter (float tolerances: the two sum in different orders)."""
    td = maps_of(kind, tiny_world)
    B, N = td[K.NODE_CLASS].shape
    g = torch.Generator().manual_seed(len(kind) + len(channels))
    torch.manual_seed(0)
    ref = GCNPolicyNet(vectors, channels, target_bias=target_bias, target_blind=target_blind)
    for conv in ref.convs:  # non-zero biases so that the bias paths are checked
        conv.bias.data.normal_(generator=g)
    fast = FastGCNPolicyNet(vectors, channels, target_bias=target_bias, target_blind=target_blind)
    fast.load_state_dict(ref.state_dict())
    fast.dedup_nodes = dedup_nodes  # the MLP once per distinct embedding
    target = td[K.TARGET].clone()
    target[1::3] = torch.randint(1, len(vectors), (len(target[1::3]),), generator=g)  # other targets on some rows
    mask = torch.rand(B, N, generator=g) < 0.4  # any nodes: poses, landmarks, padding
    mask[:, 0] = True
    done = torch.zeros(B, 1, dtype=torch.bool)
    done[1] = True
    use = mask & ~done
    if kind == "mixed":  # rows 0, 2, 5 share map and target, with different masks
        assert torch.equal(target[0], target[2]) and torch.equal(target[0], target[5])
        assert not torch.equal(mask[0], mask[2])
    want = ref(*obs(td), target, mask, done)
    got = fast(*obs(td), target, mask, done)
    torch.testing.assert_close(got[use], want[use], atol=1e-5, rtol=1e-5)
    assert bool((got[~use] == 0).all())  # 0 outside each row's mask and on done rows, as documented
    weight = torch.randn(B, N, generator=g)
    grads = []
    for net, out in ((ref, want), (fast, got)):
        (out * weight)[use].sum().backward()
        grads.append({k: torch.zeros_like(p) if p.grad is None else p.grad for k, p in net.named_parameters()})
    assert grads[0].keys() == grads[1].keys()
    for k in grads[0]:
        torch.testing.assert_close(grads[1][k], grads[0][k], atol=1e-5, rtol=1e-4)
    assert all(grad.abs().sum() > 0 for grad in grads[0].values())  # every parameter takes part


@pytest.mark.parametrize("channels", [[64], [16, 8]])
def test_embedding_of_a_subset_of_rows_equals_the_full_embedding(tiny_world, vectors, channels):
    """What forward uses: the embeddings of the allowed nodes only (the full embedding equals PyG's GCNConv:
    tests/test_gcn.py)."""
    torch.manual_seed(0)
    td = tiny_env(tiny_world).reset()
    net = FastGCNPolicyNet(vectors, gcn_channels=channels)
    for conv in net.convs:
        conv.bias.data.normal_()
    ours = net.embed(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK])
    N = td[K.NODE_CLASS].shape[1]
    rows = td[K.ACTION_MASK].reshape(-1).nonzero().squeeze(-1)
    sub = net.embed(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK], rows)
    torch.testing.assert_close(sub, ours.reshape(-1, ours.shape[-1])[rows], atol=1e-5, rtol=1e-5)
    assert rows.numel() < td.batch_size[0] * N


def test_done_rows_are_skipped_and_batch_dims_are_flattened(tiny_world, vectors):
    torch.manual_seed(3)
    td = tiny_env(tiny_world, batch_size=6).reset()
    net = FastGCNPolicyNet(vectors)
    args = [td[k] for k in POLICY_IN_KEYS[:-1]]
    full = net(*args)
    done = torch.tensor([True, False, True, False, False, True])[:, None]
    part = net(*args, done)
    assert (part[done.squeeze(1)] == 0).all()
    torch.testing.assert_close(part[~done.squeeze(1)], full[~done.squeeze(1)])
    # [2, 3] leading dims give the same logits as [6]
    two = net(*(a.reshape(2, 3, *a.shape[1:]) for a in args))
    torch.testing.assert_close(two.reshape(6, -1), full)


@pytest.mark.parametrize("channels", [[64], [16, 8]])
def test_dedup_embedding_and_gradients_equal_the_plain_computation(tiny_world, vectors, channels):
    torch.manual_seed(0)
    td = mixed_batch(tiny_world)
    net = FastGCNPolicyNet(vectors, gcn_channels=channels)
    B, N = td[K.NODE_CLASS].shape
    full = [net.embed(*obs(td), dedup=d) for d in (True, False)]
    torch.testing.assert_close(full[0], full[1], rtol=1e-6, atol=1e-7)
    # selected rows with filler slots (repeated ids), as forward packs them
    mask = td[K.ACTION_MASK]
    rows = torch.where(mask, torch.arange(B)[:, None] * N + torch.arange(N), 0).reshape(-1)
    used = mask.reshape(-1)
    part = [net.embed(*obs(td), rows, used, dedup=d)[used] for d in (True, False)]
    torch.testing.assert_close(part[0], part[1], rtol=1e-6, atol=1e-7)
    # logits and gradients through the shared embedding
    grads, logits = [], []
    weight = torch.randn(B, N)
    for d in (True, False):
        net.zero_grad()
        net.dedup_layouts = d
        out = net(*obs(td), td[K.TARGET], mask)
        (out * weight).sum().backward()
        logits.append(out.detach())
        grads.append({k: p.grad.clone() for k, p in net.named_parameters()})
    net.dedup_layouts = True
    torch.testing.assert_close(logits[0], logits[1], rtol=1e-6, atol=1e-6)
    for k in grads[0]:
        torch.testing.assert_close(grads[0][k], grads[1][k], rtol=1e-5, atol=1e-6)
    assert any(g.abs().sum() > 0 for g in grads[0].values())


def test_rows_sharing_map_and_target_get_the_plain_logits_and_gradients(tiny_world, vectors):
    torch.manual_seed(1)
    td = mixed_batch(tiny_world, rows=(0, 0, 0, 1, 1, 2, 0, 1))
    target = td[K.TARGET].clone()
    target[1] = target[0] + 1 if target[0] + 1 < len(vectors) else target[0] - 1  # same map, other target
    mask = td[K.ACTION_MASK].clone()
    mask[2, torch.nonzero(mask[2])[:3, 0]] = False  # same map and target as row 0, fewer allowed nodes
    net = FastGCNPolicyNet(vectors)
    weight = torch.randn(mask.shape)
    res = []
    for d in (True, False):
        net.zero_grad()
        net.dedup_layouts = d
        out = net(*obs(td), target, mask)
        (out * weight).sum().backward()
        res.append((out.detach(), {k: p.grad.clone() for k, p in net.named_parameters()}))
    net.dedup_layouts = True
    torch.testing.assert_close(res[0][0], res[1][0], rtol=1e-6, atol=1e-6)
    assert bool((res[0][0][~mask] == 0).all())  # 0 outside each row's own mask, as documented
    for k in res[0][1]:
        torch.testing.assert_close(res[0][1][k], res[1][1][k], rtol=1e-5, atol=1e-6)


def test_one_map_as_broadcast_views_gets_the_plain_logits_and_gradients(tiny_world, vectors):
    # a fixed-layout env hands out its map as stride-0 views; the network's one-map shortcuts must give what
    # the same batch gives as contiguous copies, and what propagating every row on its own gives
    torch.manual_seed(2)
    env = SemanticMapEnv(batch_size=8, seed=0, world=tiny_world)
    td = env.reset()
    assert td[K.NODE_CLASS].stride(0) == 0 and td[K.EDGE_INDEX].stride(0) == 0  # the premise: broadcast views
    first, inverse = layout_groups(*obs(td))
    assert first.tolist() == [0] and inverse.tolist() == [0] * 8
    changed = [t.clone() for t in obs(td)]
    changed[1][5, 0, 0] = (changed[1][5, 0, 0] + 1) % td[K.NODE_CLASS].shape[1]  # one edge of row 5 differs
    assert layout_groups(*changed)[0].numel() == 2
    net = FastGCNPolicyNet(vectors)
    weight = torch.randn(td[K.ACTION_MASK].shape)
    res = []
    for maps, dedup in ((obs(td), True), ([t.contiguous() for t in obs(td)], True), (obs(td), False)):
        net.zero_grad()
        net.dedup_layouts = dedup
        out = net(*maps, td[K.TARGET], td[K.ACTION_MASK])
        (out * weight).sum().backward()
        res.append((out.detach(), {k: p.grad.clone() for k, p in net.named_parameters()}))
    net.dedup_layouts = True
    for other in res[1:]:
        torch.testing.assert_close(res[0][0], other[0], rtol=1e-6, atol=1e-6)
        for k in res[0][1]:
            torch.testing.assert_close(res[0][1][k], other[1][k], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("fixed", [True, False])
def test_the_network_looks_for_shared_maps_once_per_forward_pass(tiny_world, vectors, fixed, monkeypatch):
    td = SemanticMapEnv(batch_size=6, seed=0, world=tiny_world).reset() if fixed else mixed_batch(tiny_world)
    calls = []
    monkeypatch.setattr(fast_gcn, "layout_groups", lambda *a: calls.append(1) or layout_groups(*a))
    net = FastGCNPolicyNet(vectors)
    out = net(*obs(td), td[K.TARGET], td[K.ACTION_MASK])
    assert len(calls) == 1  # the pairs' representatives and their embedding reuse the groups found
    net.dedup_layouts = False
    torch.testing.assert_close(out, net(*obs(td), td[K.TARGET], td[K.ACTION_MASK]), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("channels", [[64], [16, 8]])
def test_gradients_do_not_depend_on_the_thread_schedule(vectors, channels):
    """With 2 threads and without torch's deterministic mode, repeated backward passes give the same gradients bit
    for bit: the fast path gathers shared rows with index_select (its backward, index_add, sums in index order),
    not with advanced indexing (whose CPU backward accumulates in a thread-dependent order)."""
    before, det = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(2)
    torch.use_deterministic_algorithms(False)
    try:
        torch.manual_seed(0)
        td = SemanticMapEnv(batch_size=64, seed=0, targets="seen").reset()  # one map, 64 rows, several targets
        net = FastGCNPolicyNet(vectors, gcn_channels=channels)
        upstream = torch.randn(td[K.ACTION_MASK].shape, generator=torch.Generator().manual_seed(1))

        def grads():
            net.zero_grad()
            (net(*(td.get(k, None) for k in POLICY_IN_KEYS)) * upstream).sum().backward()
            return [p.grad.clone() for p in net.parameters()]

        first = grads()
        for _ in range(8):
            assert all(torch.equal(a, b) for a, b in zip(first, grads()))
    finally:
        torch.set_num_threads(before)
        torch.use_deterministic_algorithms(det)
