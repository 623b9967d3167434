"""Tests of keys_rl.nn.map_cache and its use in FastGCNPolicyNet: a value computed from a map is reused only while its
inputs are equal, and the network's logits and gradients are the same bit for bit with and without the cache."""

import pytest
import torch
from test_fast_gcn import maps_of
from test_shared_maps import obs

import keys_rl.nn.fast_gcn as fast_gcn
from keys_rl import SemanticMapEnv
from keys_rl.nn import FastGCNPolicyNet
from keys_rl.nn.map_cache import MapCache

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def test_a_value_is_reused_only_while_every_input_is_equal():
    cache, calls = MapCache(entries=1), []

    def get(*inputs):
        return cache.get("v", inputs, lambda: calls.append(inputs) or len(calls))

    x = torch.arange(6).view(2, 3)
    assert get(x, None, 3) == 1
    assert get(x.clone(), None, 3) == 1  # equal values, another tensor: a hit
    x_changed = x.clone()
    x_changed[1, 2] = 7
    for other in [(x_changed, None, 3), (x.to(torch.int32), None, 3), (x.reshape(3, 2), None, 3), (x, None, 4),
                  (x, x, 3), (x[:1], None, 3)]:
        before = len(calls)
        assert get(*other) == before + 1  # any other value, dtype, shape or plain input: computed again
        assert get(x, None, 3) == before + 2  # ... and the one entry is the last inputs'
    x.add_(1)  # the stored inputs are copies: writing into the caller's tensor is a miss, not a stale hit
    assert get(x, None, 3) == len(calls)
    assert cache.get("other", (x,), lambda: "b") == "b"  # names are separate entries


def test_the_last_entries_used_are_kept():
    cache, calls = MapCache(entries=2), []

    def get(i):
        return cache.get("v", (torch.tensor([i]),), lambda: calls.append(i) or i * 10)

    assert [get(i) for i in (1, 2, 1, 3, 1, 2)] == [10, 20, 10, 30, 10, 20]
    assert calls == [1, 2, 3, 2]  # 1 was used again after 2, so 3 pushed 2 out


def test_large_inputs_and_inference_mode_are_not_kept():
    cache, calls = MapCache(max_elements=10), []
    big = torch.zeros(11)
    for _ in range(2):
        cache.get("v", (big,), lambda: calls.append(1))
    assert len(calls) == 2
    cache = MapCache()
    with torch.inference_mode():
        value = cache.get("v", (torch.zeros(2),), lambda: torch.ones(2))
    assert value.is_inference() and not any(cache._entries.values())  # such a tensor could not enter a later autograd graph


@pytest.mark.parametrize("kind", ["fixed", "mixed"])
@pytest.mark.parametrize("channels,dedup_nodes,similarity", [([64], False, False), ([16, 8], False, False),
                                                             ([64], True, False), ([64], True, True), ([64], False, True)])
def test_the_fast_net_gives_the_same_logits_and_gradients_with_the_cache(tiny_world, vectors, monkeypatch, kind,
                                                                         channels, dedup_nodes, similarity):
    """Bit for bit, over calls on one map (the 2nd, 4th and 5th hit: they compute no class weights), on another, and
    on the first with other nodes asked for."""
    g = torch.Generator().manual_seed(3)
    inputs = []
    other = SemanticMapEnv(batch_size=3, seed=1, world=tiny_world, fresh_layouts=True).reset()  # maps of no other batch
    for maps in (maps_of(kind, tiny_world), other):
        maps = obs(maps)
        B, N = maps[0].shape
        mask = torch.rand(B, N, generator=g) < 0.5
        mask[:, 0] = True
        inputs.append((*maps, torch.randint(1, len(vectors), (B,), generator=g), mask))
    nodes, mask = inputs[0][-1].clone(), inputs[0][-1]
    nodes[:, 1] = not bool(mask[:, 1].any())  # the same map with other nodes asked for (in every pair's union)
    inputs.append((*inputs[0][:-1], nodes))
    nets = []
    for cached in (False, True):
        torch.manual_seed(0)
        net = FastGCNPolicyNet(vectors, channels, similarity="bilinear" if similarity else False)
        net.dedup_nodes, net.cache_maps = dedup_nodes, cached
        nets.append(net)
    computed = []
    weights = fast_gcn.FastGCNPolicyNet._class_weights
    monkeypatch.setattr(fast_gcn.FastGCNPolicyNet, "_class_weights",
                        lambda self, *a: computed.append(self.cache_maps) or weights(self, *a))
    misses = []
    for which in (0, 0, 1, 0, 0, 2):  # map 0 and map 1 each keep their entries
        before = computed.count(True)
        out, grads = [], []
        weight = torch.randn(inputs[which][-1].shape, generator=g)
        for net in nets:
            net.zero_grad()
            logits = net(*inputs[which])
            (logits * weight).sum().backward()
            out.append(logits)
            grads.append([p.grad.clone() for p in net.parameters() if p.grad is not None])
        assert torch.equal(out[0], out[1])
        assert all(torch.equal(a, b) for a, b in zip(*grads, strict=True))
        misses.append(computed.count(True) > before)
    # (a deeper GCN's first layer embeds every node, whichever are asked for: the last call hits there)
    assert misses == [True, False, True, False, False, len(channels) == 1]
    assert computed.count(False) >= 6  # the uncached net computes them at every call
