"""Tests of keys_rl.objectives.proxy: ProxyLoss takes any per-node logits network or actor, not only the GCN."""

import ast
from pathlib import Path

import torch
from torch import nn

from keys_rl import keys as K
from keys_rl.compute import Compute
from keys_rl.nn import GCNPolicyNet, build_actor, make_actor, policy_net
from keys_rl.objectives import ProxyLoss
from keys_rl.pretrain import proxy_batch
from keys_rl.world import Ontology, WorldConfig

ONTO = Ontology.load("paper")
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}


class ClassScores(nn.Module):
    """A logits network that is no GCN: a learned score per node class, on the nodes of ``mask``."""

    def __init__(self, num_classes: int):
        super().__init__()
        self.score = nn.Embedding(num_classes, 1)

    def forward(self, node_class, edge_index, edge_mask, target, mask, done=None):
        return torch.where(mask, self.score(node_class).squeeze(-1), 0.0)


def batch(seed=0, n=8, queries_per_map=None):
    return proxy_batch(n, WorldConfig(num_poses=40, landmarks_min=8, landmarks_max=20), ONTO,
                       torch.Generator().manual_seed(seed), queries_per_map=queries_per_map)


def test_the_actor_and_its_network_give_the_same_logits_loss_and_gradients():
    actor = build_actor(MODEL, None, ONTO)
    td = batch()
    td.del_(K.ACTION_MASK)  # the actor is run with the poses as its mask, whatever the batch holds
    logits = ProxyLoss.pose_logits(actor, td)
    assert torch.equal(logits, ProxyLoss.pose_logits(policy_net(actor), td))
    grads = []
    for network in (actor, policy_net(actor)):
        actor.zero_grad()
        ProxyLoss(network)(td)["loss_proxy"].backward()
        grads.append([p.grad.clone() for p in actor.parameters()])
    for a, b in zip(*grads):
        assert torch.equal(a, b)


def test_a_network_that_is_no_gcn_trains_on_the_proxy_task():
    net = ClassScores(len(ONTO.classes))
    td = batch(1)
    for network in (net, make_actor(net)):
        torch.testing.assert_close(ProxyLoss.pose_logits(network, td),
                                   torch.where(td[K.POSE_MASK], net.score(td[K.NODE_CLASS]).squeeze(-1), 0.0))
    loss_fn = ProxyLoss(make_actor(net))
    opt = torch.optim.SGD(loss_fn.parameters(), lr=1.0)
    before = loss_fn(td)["loss_proxy"].item()
    for _ in range(20):
        opt.zero_grad()
        loss_fn(td)["loss_proxy"].backward()
        opt.step()
    assert loss_fn(td)["loss_proxy"].item() < before


def test_the_objectives_do_not_import_the_gcn():
    """The losses depend on the actor interface and generic distribution helpers, not on a network class."""
    package = Path(__file__).resolve().parent.parent / "keys_rl" / "objectives"
    imported = {alias.name for path in package.glob("*.py") for node in ast.walk(ast.parse(path.read_text()))
                if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("keys_rl.nn")
                for alias in node.names}
    assert imported and imported <= {"masked_categorical_keys", "masked_probs"}


def test_rows_with_several_queries_per_map_propagate_each_map_once(monkeypatch):
    """Per-map queries (``proxy.queries_per_map``): 2 maps x 6 classes are 12 rows but 2 GCN passes (counted in
    ``compute=fast``'s :meth:`_embed`; fastest also shares equal nodes)."""
    actor = build_actor(MODEL, None, ONTO, Compute("fast"))
    net, passes = policy_net(actor), []
    embed = net._embed
    monkeypatch.setattr(net, "_embed", lambda node_class, *a: passes.append(node_class.shape[0]) or embed(node_class, *a))
    td = batch(n=2, queries_per_map=6)
    ProxyLoss(actor)(td)["loss_proxy"].backward()
    assert td.batch_size == torch.Size([12]) and passes == [2]


def test_per_map_queries_give_the_reference_networks_loss_and_gradients():
    """The shared GCN pass is the same computation as the reference network row by row."""
    actor = build_actor(MODEL, None, ONTO)
    fast = policy_net(actor)
    ref = GCNPolicyNet(fast.class_vectors, gcn_channels=fast.gcn_channels, mlp_channels=fast.mlp_channels)
    ref.load_state_dict(fast.state_dict())
    td = batch(seed=3, n=3, queries_per_map=4)
    assert_same_loss_and_grads(proxy_loss_and_grads(fast, td), proxy_loss_and_grads(ref, td))


def test_merged_blank_poses_give_the_loss_and_gradients_of_all_poses():
    """``merge_blank_poses``: a pose that sees no landmark embeds as ReLU(b) in the one-layer GCN, so scoring one
    of them per row with their count as weight is the mean over all poses (the same draws: merging takes no RNG)."""
    actor = build_actor(MODEL, None, ONTO)
    world = WorldConfig(num_poses=40, landmarks_min=8, landmarks_max=20)
    full, merged = (proxy_batch(3, world, ONTO, torch.Generator().manual_seed(5), queries_per_map=4, merge_blank_poses=m)
                    for m in (False, True))
    assert torch.equal(full[K.PROXY_LABEL], merged[K.PROXY_LABEL])
    weight = merged[K.PROXY_WEIGHT]
    assert torch.equal(weight.sum(1), full[K.POSE_MASK].sum(1).float())
    assert (weight > 0).sum() < 0.8 * full[K.POSE_MASK].sum()  # a fifth of the poses or more see no landmark here
    assert_same_loss_and_grads(*(proxy_loss_and_grads(actor, td) for td in (full, merged)))


def proxy_loss_and_grads(module, td):
    """``(loss, [grad of each parameter])`` of :class:`ProxyLoss` on ``td``, from zeroed gradients."""
    module.zero_grad()
    loss = ProxyLoss(module)(td)["loss_proxy"]
    loss.backward()
    return loss.detach(), [p.grad.clone() for p in module.parameters()]


def assert_same_loss_and_grads(a, b):
    torch.testing.assert_close(a[0], b[0])
    for ga, gb in zip(a[1], b[1], strict=True):
        torch.testing.assert_close(ga, gb, rtol=1e-4, atol=1e-6)
