"""HedgedPolicyNet: the aware network on familiar targets, the blind one on far words, a mixture between."""

import pytest
import torch

from keys_rl import SemanticMapEnv
from keys_rl.errors import ConfigError
from keys_rl.nn import GCNPolicyNet, build_net, make_actor
from keys_rl.nn.hedge import HedgedPolicyNet, max_similarity
from keys_rl.world import Ontology, WorldConfig, class_vectors

WORLD = WorldConfig(num_poses=40, landmarks_min=8, landmarks_max=20)


def nets(onto):
    table = class_vectors(list(onto.classes))
    torch.manual_seed(0)
    return build_net({}, table), build_net({"target_blind": True}, table)


def inputs(onto, targets):
    env = SemanticMapEnv(batch_size=len(targets), seed=0, ontology=onto, world=WORLD)
    td = env.reset()
    return td["node_class"], td["edge_index"], td["edge_mask"], torch.tensor(targets), td["action_mask"], td["done"]


def test_gate_follows_similarity_to_training_targets():
    onto = Ontology.load("household@fold0of5")
    aware, blind = nets(onto)
    seen, unseen = onto.target_ids("seen"), onto.target_ids("unseen")
    net = HedgedPolicyNet(aware, blind, seen, low=0.4, high=0.7)
    assert bool((net.gate(seen) == 1).all())
    s = max_similarity(aware.class_vectors[unseen], aware.class_vectors[seen])
    g = net.gate(unseen)
    assert bool(((s <= 0.4) <= (g == 0)).all()) and bool(((s >= 0.7) <= (g == 1)).all())
    assert bool((g[(s > 0.4) & (s < 0.7)] > 0).all()) and bool((g[(s > 0.4) & (s < 0.7)] < 1).all())
    assert torch.allclose(g, ((s - 0.4) / 0.3).clamp(0, 1))


def test_logits_are_the_aware_the_blind_or_their_mixture():
    onto = Ontology.load("household@fold0of5")
    aware, blind = nets(onto)
    seen = onto.target_ids("seen")
    x = inputs(onto, [int(seen[0]), int(seen[5])])
    familiar = HedgedPolicyNet(aware, blind, seen, low=0.2, high=0.9)
    assert torch.equal(familiar(*x), aware(*x))
    far = HedgedPolicyNet(aware, blind, seen, low=1.5, high=2.0)  # no word is this close: always blind
    assert torch.equal(far(*x), blind(*x))
    half = HedgedPolicyNet(aware, blind, seen, low=-1.0, high=3.0)  # gate (1 + 1) / 4 = 0.5 on training targets
    assert torch.allclose(half(*x), 0.5 * aware(*x) + 0.5 * blind(*x), atol=1e-5)
    assert not torch.allclose(aware(*x), blind(*x))
    ensemble = HedgedPolicyNet(aware, blind, seen, low=-3.0, high=-2.0, top=0.25)  # the same weight for every word
    assert bool((ensemble.gate(onto.target_ids("unseen")) == 0.25).all())
    assert torch.allclose(ensemble(*x), 0.25 * aware(*x) + 0.75 * blind(*x), atol=1e-5)


def test_hedged_actor_plays_an_episode():
    onto = Ontology.load("household@fold1of5")
    aware, blind = nets(onto)
    actor = make_actor(HedgedPolicyNet(aware, blind, onto.target_ids("seen"), low=0.3, high=0.6))
    env = SemanticMapEnv(batch_size=4, seed=1, ontology=onto, world=WORLD, targets="unseen")
    td = env.rollout(10, actor, break_when_all_done=True)
    assert bool(td["action_mask"].gather(-1, td["action"][..., None]).all())


def test_bad_thresholds_and_tables_are_refused():
    onto = Ontology.load("paper")
    table = class_vectors(list(onto.classes))
    with pytest.raises(ConfigError, match="low < high"):
        HedgedPolicyNet(GCNPolicyNet(table), GCNPolicyNet(table), onto.target_ids("seen"), low=0.7, high=0.3)
    with pytest.raises(ConfigError, match=r"\[0, 1\]"):
        HedgedPolicyNet(GCNPolicyNet(table), GCNPolicyNet(table), onto.target_ids("seen"), low=0.3, high=0.7, top=1.5)
    with pytest.raises(ConfigError, match="class table"):
        HedgedPolicyNet(GCNPolicyNet(table), GCNPolicyNet(table[:5]), onto.target_ids("seen"), low=0.3, high=0.7)
