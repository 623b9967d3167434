"""Tests of keys_rl.nn.actor: the actor samples allowed nodes with their log-probability; building from a config."""

import pytest
import torch
from tensordict import TensorDict
from test_gcn import tiny_env
from torchrl.modules import MaskedCategorical

from keys_rl import keys as K
from keys_rl.errors import ConfigError
from keys_rl.nn import POLICY_IN_KEYS, FastGCNPolicyNet, GCNPolicyNet, build_actor, build_net, make_actor, policy_net
from keys_rl.world import Ontology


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
    logits = net(*(td[k] for k in POLICY_IN_KEYS[:5]))
    poisoned = torch.where(mask, logits, torch.tensor(1e4))
    torch.testing.assert_close(MaskedCategorical(logits=poisoned, mask=mask).probs, dist.probs)


def test_build_actor_from_config_and_bad_channels():
    actor = build_actor({"gcn_channels": [32], "mlp_channels": [16]}, {"preprocess": "unit"}, Ontology.load("paper"))
    net = policy_net(actor)
    assert isinstance(net, FastGCNPolicyNet)  # build_net: the fast form, a GCNPolicyNet
    assert isinstance(build_net({"gcn_channels": [32], "mlp_channels": [16]}, net.class_vectors), FastGCNPolicyNet)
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
