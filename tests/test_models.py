"""Tests of keys_rl.models: GCN propagation vs PyG GCNConv, logits, masking, episode cache."""

import pytest
import torch
from tensordict import TensorDict
from torch_geometric.nn import GCNConv

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.nn import POLICY_IN_KEYS, EpisodeParamsCache, GCNPolicyNet, build_actor, make_actor, policy_net
from keys_rl.world import Ontology
from keys_rl.world import class_vectors


@pytest.fixture(scope="module")
def vectors():
    return class_vectors(list(Ontology.load("paper").classes))


def tiny_env(tiny_world, batch_size=5, seed=0, **kw):
    return SemanticMapEnv(batch_size=batch_size, seed=seed, world=tiny_world, fresh_layouts=True, **kw)


def pyg_embed(convs, vectors, td):
    """Reference: PyG GCNConv layers (+ReLU) on the real nodes/edges of each row, one row at a time."""
    out = []
    for b in range(td.batch_size[0]):
        real = td[K.NODE_MASK][b]
        x = vectors[td[K.NODE_CLASS][b][real]]
        ei = td[K.EDGE_INDEX][b][:, td[K.EDGE_MASK][b]]
        ei = torch.cat([ei, ei.flip(0)], 1)  # undirected: both directions
        for conv in convs:
            x = torch.relu(conv(x, ei))
        out.append(x)
    return out


@pytest.mark.parametrize("channels", [[64], [16, 8]])
def test_gcn_propagation_equals_pyg_gcnconv(tiny_world, vectors, channels):
    torch.manual_seed(0)
    td = tiny_env(tiny_world).reset()
    assert not td[K.NODE_MASK].all() and not td[K.EDGE_MASK].all()  # padding nodes and edges are present
    net = GCNPolicyNet(vectors, gcn_channels=channels)
    for conv in net.convs:  # non-zero biases so that the bias path is checked
        conv.bias.data.normal_()
    convs = []
    for layer in net.convs:
        conv = GCNConv(layer.in_channels, layer.out_channels)
        conv.load_state_dict(layer.state_dict())
        convs.append(conv)
    ours = net.embed(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK])
    ref = pyg_embed(convs, vectors, td)
    for b, r in enumerate(ref):
        torch.testing.assert_close(ours[b][td[K.NODE_MASK][b]], r, atol=1e-5, rtol=1e-5)
    # a subset of rows (what forward uses) gives the same values
    N = td[K.NODE_CLASS].shape[1]
    rows = td[K.ACTION_MASK].reshape(-1).nonzero().squeeze(-1)
    sub = net.embed(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK], rows)
    torch.testing.assert_close(sub, ours.reshape(-1, ours.shape[-1])[rows], atol=1e-5, rtol=1e-5)
    assert rows.numel() < td.batch_size[0] * N


def reference_logits(net, td):
    """Plain dense computation: z for every node, z_target, concatenation, MLP at every node."""
    z = net.embed(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK])  # [B, N, F]
    zt = net.embed_target(td[K.TARGET])[:, None].expand_as(z)
    h = torch.cat([z, zt], -1)
    for i, layer in enumerate(net.mlp):
        h = layer(h if i == 0 else torch.relu(h))
    return h.squeeze(-1)


@pytest.mark.parametrize("target_bias", [False, True])
def test_logits_match_dense_reference_on_allowed_nodes(tiny_world, vectors, target_bias):
    torch.manual_seed(1)
    env = tiny_env(tiny_world)
    td = env.reset()
    net = GCNPolicyNet(vectors, target_bias=target_bias)
    for conv in net.convs:
        conv.bias.data.normal_()
    td = env.step(td.set(K.ACTION, env.rand_action(td)[K.ACTION]))["next"]  # a visited pose is now masked
    logits = net(*(td[k] for k in POLICY_IN_KEYS[:-1]))
    ref = reference_logits(net, td)
    mask = td[K.ACTION_MASK]
    torch.testing.assert_close(logits[mask], ref[mask], atol=1e-5, rtol=1e-5)
    # and the gradients of every parameter (the shortcuts of forward: shared node half, 2-d MLP, in-place ReLUs)
    weight = torch.randn(mask.shape)
    grads = []
    for out in (logits, ref):
        net.zero_grad()
        (out * weight)[mask].sum().backward()
        grads.append({k: p.grad.clone() for k, p in net.named_parameters() if p.grad is not None})
    assert grads[0].keys() == grads[1].keys() and grads[0]
    for k in grads[0]:
        torch.testing.assert_close(grads[0][k], grads[1][k], atol=1e-5, rtol=1e-4)
    assert torch.isfinite(logits).all() and (logits[~mask] == 0).all()
    # the target embedding is relu(y_t Theta) (+ bias only when asked)
    conv = net.convs[0]
    y = net.class_vectors[td[K.TARGET]]
    expected = torch.relu(y @ conv.lin.weight.T + (conv.bias if target_bias else 0.0))
    torch.testing.assert_close(net.embed_target(td[K.TARGET]), expected)


def test_paper_architecture_sizes(vectors):
    net = GCNPolicyNet(vectors)
    assert [tuple(m.weight.shape) for m in net.mlp] == [(64, 128), (32, 64), (1, 32)]
    assert tuple(net.convs[0].lin.weight.shape) == (64, vectors.shape[1])
    assert not net.class_vectors.requires_grad and "class_vectors" in dict(net.named_buffers())
    assert "class_vectors" not in dict(net.named_parameters())


def test_sampled_actions_respect_mask_and_masked_logits_are_irrelevant(tiny_world, vectors):
    torch.manual_seed(2)
    env = tiny_env(tiny_world, batch_size=8)
    actor = make_actor(GCNPolicyNet(vectors))
    td = env.reset()
    for _ in range(4):  # a few steps so that visited poses are masked too
        td = env.step(actor(td))["next"]
    mask = td[K.ACTION_MASK]
    for _ in range(50):
        a = actor(td.clone())[K.ACTION]
        assert mask.gather(1, a[:, None]).all()
    dist = actor.get_dist(td.clone())
    assert (dist.probs[~mask] == 0).all()
    # huge logits on masked nodes (landmarks, visited poses) do not change the distribution
    net = policy_net(actor)
    logits = net(*(td[k] for k in POLICY_IN_KEYS[:-1]))
    poisoned = torch.where(mask, logits, torch.tensor(1e4))
    from torchrl.modules import MaskedCategorical

    torch.testing.assert_close(MaskedCategorical(logits=poisoned, mask=mask).probs, dist.probs)


def test_done_rows_are_skipped_and_batch_dims_are_flattened(tiny_world, vectors):
    torch.manual_seed(3)
    td = tiny_env(tiny_world, batch_size=6).reset()
    net = GCNPolicyNet(vectors)
    args = [td[k] for k in POLICY_IN_KEYS[:-1]]
    full = net(*args)
    done = torch.tensor([True, False, True, False, False, True])[:, None]
    part = net(*args, done)
    assert (part[done.squeeze(1)] == 0).all()
    torch.testing.assert_close(part[~done.squeeze(1)], full[~done.squeeze(1)])
    # [2, 3] leading dims give the same logits as [6]
    two = net(*(a.reshape(2, 3, *a.shape[1:]) for a in args))
    torch.testing.assert_close(two.reshape(6, -1), full)


def test_episode_cache_reproduces_the_plain_actor(tiny_world, vectors):
    env = tiny_env(tiny_world, batch_size=7)
    actor = make_actor(GCNPolicyNet(vectors))
    rollouts = []
    for policy in (actor, EpisodeParamsCache(actor)):
        env.set_seed(5)
        torch.manual_seed(5)
        with torch.no_grad():
            rollouts.append(env.rollout(env.budget, policy, break_when_all_done=True))
    a, b = rollouts
    assert a.shape == b.shape
    assert torch.equal(a[K.ACTION], b[K.ACTION])
    torch.testing.assert_close(a[K.SAMPLE_LOG_PROB], b[K.SAMPLE_LOG_PROB])
    cache = EpisodeParamsCache(actor)
    with pytest.raises(RuntimeError, match="mid-episode"):
        td = env.reset()
        td = env.step(actor(td))["next"]
        cache(td)


def test_build_actor_from_config_and_bad_channels():
    from keys_rl.errors import ConfigError

    actor = build_actor({"gcn_channels": [32], "mlp_channels": [16]}, {"preprocess": "unit"}, Ontology.load("paper"))
    net = policy_net(actor)
    assert [tuple(m.weight.shape) for m in net.mlp] == [(16, 64), (1, 16)]
    torch.testing.assert_close(net.class_vectors[1:].norm(dim=1), torch.ones(net.num_classes - 1))
    with pytest.raises(ConfigError, match="model.gcn_channels"):
        GCNPolicyNet(net.class_vectors, gcn_channels=[])
    with pytest.raises(ConfigError, match="model.name"):
        GCNPolicyNet.from_config({"name": "gat"}, net.class_vectors)


def test_actor_writes_log_prob_of_its_action(tiny_world, vectors):
    torch.manual_seed(4)
    td = tiny_env(tiny_world, batch_size=3).reset()
    actor = make_actor(GCNPolicyNet(vectors))
    out = actor(td)
    dist = actor.get_dist(TensorDict({k: out[k] for k in actor.in_keys if k in out.keys()}, batch_size=[3]))
    torch.testing.assert_close(out[K.SAMPLE_LOG_PROB], dist.log_prob(out[K.ACTION]))
