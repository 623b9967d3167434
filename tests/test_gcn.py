"""Tests of keys_rl.nn.gcn, the reference network: GCNLayer and the embedding vs PyG GCNConv, the forward vs the
paper's dense formula, the architecture and its state_dict."""

import pytest
import torch
from torch_geometric.nn import GCNConv

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.nn import POLICY_IN_KEYS, FastGCNPolicyNet, GCNLayer, GCNPolicyNet

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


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


def pyg_convs(net):
    """PyG GCNConv layers holding the weights of ``net``'s GCN layers."""
    convs = []
    for layer in net.convs:
        conv = GCNConv(layer.in_channels, layer.out_channels)
        conv.load_state_dict(layer.state_dict())
        convs.append(conv)
    return convs


def test_gcn_layer_equals_pyg_gcnconv():
    """GCNLayer.forward on a padded batch of random graphs (features of any kind, padding nodes and edges) is PyG's
    GCNConv on each row's real graph, with the same weights."""
    g = torch.Generator().manual_seed(0)
    B, N, E, d = 3, 9, 12, 5
    layer = GCNLayer(d, 4)
    layer.bias.data.normal_(generator=g)
    conv = GCNConv(d, 4)
    conv.load_state_dict(layer.state_dict())
    x = torch.randn(B, N, d, generator=g)
    nodes = [9, 6, 4]  # real nodes per row; the others are padding
    edge_index = torch.zeros(B, 2, E, dtype=torch.long)
    edge_mask = torch.zeros(B, E, dtype=torch.bool)
    for b, n in enumerate(nodes):
        pairs = torch.combinations(torch.arange(n))  # no self-loops, no duplicates
        pick = pairs[torch.randperm(len(pairs), generator=g)[: min(E - 2, len(pairs))]]
        edge_index[b, :, : len(pick)] = pick.T
        edge_mask[b, : len(pick)] = True
    out = layer(x, edge_index, edge_mask)
    assert out.shape == (B, N, 4)
    for b, n in enumerate(nodes):
        ei = edge_index[b][:, edge_mask[b]]
        want = conv(x[b, :n], torch.cat([ei, ei.flip(0)], 1))
        torch.testing.assert_close(out[b, :n], want, atol=1e-5, rtol=1e-5)
        # padding nodes are isolated: their output is x Theta + b
        torch.testing.assert_close(out[b, n:], layer.lin(x[b, n:]) + layer.bias, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("net_class", [GCNPolicyNet, FastGCNPolicyNet])
@pytest.mark.parametrize("channels", [[64], [16, 8]])
def test_gcn_propagation_equals_pyg_gcnconv(tiny_world, vectors, channels, net_class):
    """The embeddings of the reference and of the fast network are PyG ``GCNConv``'s with the same weights."""
    torch.manual_seed(0)
    td = tiny_env(tiny_world).reset()
    assert not td[K.NODE_MASK].all() and not td[K.EDGE_MASK].all()  # padding nodes and edges are present
    net = net_class(vectors, gcn_channels=channels)
    for conv in net.convs:  # non-zero biases so that the bias path is checked
        conv.bias.data.normal_()
    ours = net.embed(td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK])
    ref = pyg_embed(pyg_convs(net), vectors, td)
    for b, r in enumerate(ref):
        torch.testing.assert_close(ours[b][td[K.NODE_MASK][b]], r, atol=1e-5, rtol=1e-5)


def dense_logits(net, td):
    """The paper's formula with dense matrices, row by row: Z = relu(D^-1/2 (A + I) D^-1/2 Y Theta + b) per layer,
    z_t = relu(y_t Theta) (+ b with target_bias), logits = MLP([z_i || z_t]) at every node."""
    out = []
    for b in range(td.batch_size[0]):
        N = td[K.NODE_CLASS].shape[1]
        u, v = td[K.EDGE_INDEX][b][:, td[K.EDGE_MASK][b]]
        A = torch.zeros(N, N)
        A[u, v] = A[v, u] = 1.0
        A_hat = A.fill_diagonal_(0.0) + torch.eye(N)
        d = A_hat.sum(1).rsqrt()
        P = d[:, None] * A_hat * d[None, :]
        z, zt = net.class_vectors[td[K.NODE_CLASS][b]], net.class_vectors[td[K.TARGET][b]]
        for conv in net.convs:
            z = torch.relu(P @ z @ conv.lin.weight.T + conv.bias)
            zt = torch.relu(zt @ conv.lin.weight.T + (conv.bias if net.target_bias else 0.0))
        h = torch.cat([z, zt.expand_as(z)], -1)
        for k, layer in enumerate(net.mlp):
            h = layer(h if k == 0 else torch.relu(h))
        out.append(h.squeeze(-1))
    return torch.stack(out)


@pytest.mark.parametrize("channels,target_bias", [([64], False), ([64], True), ([16, 8], False)])
def test_forward_is_the_papers_dense_formula(tiny_world, vectors, channels, target_bias):
    torch.manual_seed(1)
    td = tiny_env(tiny_world, batch_size=6).reset()
    net = GCNPolicyNet(vectors, gcn_channels=channels, target_bias=target_bias)
    for conv in net.convs:
        conv.bias.data.normal_()
    args = [td[k] for k in POLICY_IN_KEYS[:4]]
    logits = net(*args)
    torch.testing.assert_close(logits, dense_logits(net, td), atol=1e-5, rtol=1e-5)
    assert torch.isfinite(logits).all()  # every node has a logit: the distribution masks them
    # the target embedding is relu(y_t Theta) (+ bias only when asked)
    conv = net.convs[0]
    y = net.class_vectors[td[K.TARGET]]
    expected = torch.relu(y @ conv.lin.weight.T + (conv.bias if target_bias else 0.0))
    if len(channels) == 1:
        torch.testing.assert_close(net.embed_target(td[K.TARGET]), expected)
    # [2, 3] leading dims give the same logits as [6]
    two = net(*(a.reshape(2, 3, *a.shape[1:]) for a in args))
    torch.testing.assert_close(two.reshape(6, -1), logits)


def test_paper_architecture_sizes(vectors):
    net = GCNPolicyNet(vectors)
    assert [tuple(m.weight.shape) for m in net.mlp] == [(64, 128), (32, 64), (1, 32)]
    assert tuple(net.convs[0].lin.weight.shape) == (64, vectors.shape[1])
    assert not net.class_vectors.requires_grad and "class_vectors" in dict(net.named_buffers())
    assert "class_vectors" not in dict(net.named_parameters())
    assert list(net.state_dict()) == ["class_vectors", "convs.0.bias", "convs.0.lin.weight", "mlp.0.weight",
                                      "mlp.0.bias", "mlp.1.weight", "mlp.1.bias", "mlp.2.weight", "mlp.2.bias"]
    # the fast form has the same parameters, initialised the same from the same seed
    torch.manual_seed(0)
    ref = GCNPolicyNet(vectors).state_dict()
    torch.manual_seed(0)
    fast = FastGCNPolicyNet(vectors).state_dict()
    assert list(fast) == list(ref) and all(torch.equal(fast[k], ref[k]) for k in ref)
