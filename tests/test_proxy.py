"""Tests of keys_rl.objectives.proxy: ProxyLoss takes any per-node logits network or actor, not only the GCN."""

import ast
from pathlib import Path

import torch
from torch import nn

from keys_rl import keys as K
from keys_rl.nn import build_actor, make_actor, policy_net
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


def batch(seed=0):
    return proxy_batch(8, WorldConfig(num_poses=40, landmarks_min=8, landmarks_max=20), ONTO,
                       torch.Generator().manual_seed(seed))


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
    loss_fn = ProxyLoss(make_actor(net), pos_weight=2.0)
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
