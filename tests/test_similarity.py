"""The target-landmark similarity option (model.similarity): the fast path gives the reference's logits and
gradients, the feature is what its formula says, checkpoints record the option and refuse a mismatch."""

import pytest
import torch
from test_fast_gcn import maps_of
from test_shared_maps import obs

from keys_rl import keys as K
from keys_rl.store.checkpoint import CheckpointMismatchError, load_checkpoint, load_policy, load_weights, save_checkpoint
from keys_rl.conf import group_defaults
from keys_rl.errors import ConfigError
from keys_rl.nn import FastGCNPolicyNet, GCNPolicyNet, build_actor, policy_net
from keys_rl.world import Ontology

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels

ONTO = Ontology.load("paper")


@pytest.mark.parametrize("kind", ["mixed", "fixed", "distinct"])
@pytest.mark.parametrize("channels,dedup_nodes", [([64], False), ([16, 8], False), ([64], True)])  # dedup: 1 layer
def test_fast_logits_and_gradients_equal_the_reference(tiny_world, vectors, kind, channels, dedup_nodes):
    td = maps_of(kind, tiny_world)
    B, N = td[K.NODE_CLASS].shape
    mode = "bilinear"
    g = torch.Generator().manual_seed(len(kind) + len(mode))
    ref = GCNPolicyNet(vectors, channels, similarity=mode, similarity_rank=4)
    for p in ref.target_similarity.parameters():  # larger weights than the init, so the feature moves the logits
        p.data.normal_(generator=g)
    fast = FastGCNPolicyNet(vectors, channels, similarity=mode, similarity_rank=4)
    fast.load_state_dict(ref.state_dict())
    fast.dedup_nodes = dedup_nodes
    target = td[K.TARGET].clone()
    target[1::3] = torch.randint(1, len(vectors), (len(target[1::3]),), generator=g)
    mask = torch.rand(B, N, generator=g) < 0.4
    mask[:, 0] = True
    done = torch.zeros(B, 1, dtype=torch.bool)
    done[1] = True
    use = mask & ~done
    want, got = ref(*obs(td), target, mask, done), fast(*obs(td), target, mask, done)
    torch.testing.assert_close(got[use], want[use], atol=1e-5, rtol=1e-5)
    plain = GCNPolicyNet(vectors, channels)  # the same weights without the feature give other logits
    plain.load_state_dict({k: v for k, v in ref.state_dict().items() if not k.startswith("target_similarity")})
    assert not torch.allclose(plain(*obs(td), target, mask)[use], want[use], atol=1e-3)
    weight = torch.randn(B, N, generator=g)
    grads = []
    for net, out in ((ref, want), (fast, got)):
        (out * weight)[use].sum().backward()
        grads.append({k: p.grad for k, p in net.named_parameters()})
    for k in grads[0]:
        torch.testing.assert_close(grads[1][k], grads[0][k], atol=1e-5, rtol=1e-4)
    assert all(grads[0][k].abs().sum() > 0 for k in grads[0] if k.startswith("target_similarity"))


def test_bilinear_feature_is_the_propagated_bilinear_form(tiny_world, vectors):
    """s_i = (sum_j A_n,ij y_j V) * (y_target U): checked against a dense normalised adjacency built by hand."""
    td = maps_of("distinct", tiny_world)
    node_class, edge_index, edge_mask = obs(td)
    net = GCNPolicyNet(vectors, similarity="bilinear", similarity_rank=4)
    sim, target = net.target_similarity, td[K.TARGET]
    s = net.similarity_features(node_class, edge_index, edge_mask, target)
    for b in range(node_class.shape[0]):
        N = node_class.shape[1]
        A = torch.eye(N)
        e = edge_index[b][:, edge_mask[b]]
        A[e[0], e[1]] = A[e[1], e[0]] = 1.0
        d = A.sum(1).rsqrt()
        g = (d[:, None] * A * d[None]) @ sim.node_proj(vectors[node_class[b]])
        torch.testing.assert_close(s[b], g * sim.target_proj(vectors[target[b]]), atol=1e-5, rtol=1e-5)
    assert s.abs().max() > 0.01


def test_option_is_off_by_default_and_checked():
    assert group_defaults("model", "gcn")["similarity"] is False
    assert policy_net(build_actor({}, None, ONTO)).target_similarity is None
    with pytest.raises(ConfigError, match="model.similarity='dot'.*false or bilinear"):
        build_actor({"similarity": "dot"}, None, ONTO)
    with pytest.raises(ConfigError, match="model.similarity='cosine'.*removed in issue #31"):
        build_actor({"similarity": "cosine"}, None, ONTO)
    with pytest.raises(ConfigError, match="model.similarity_rank=0"):
        build_actor({"similarity": "bilinear", "similarity_rank": 0}, None, ONTO)
    with pytest.raises(ConfigError, match="model.history"):
        build_actor({"similarity": "bilinear", "history": True}, None, ONTO)


def test_similarity_is_an_architecture_field_of_checkpoints(tmp_path):
    cfg = {"similarity": "bilinear", "similarity_rank": 4}
    actor = build_actor(cfg, None, ONTO)
    path = save_checkpoint(tmp_path / "sim.pt", actor, model_cfg=cfg, vocab_cfg=None, ontology=ONTO)
    assert load_checkpoint(path)["model"]["similarity"] == "bilinear"
    restored = policy_net(load_policy(path))
    assert restored.target_similarity.mode == "bilinear" and restored.target_similarity.lin.in_features == 4
    with pytest.raises(CheckpointMismatchError, match=r"model\.similarity.*bilinear.*False"):
        load_weights(build_actor({}, None, ONTO), path, model_cfg={})
    with pytest.raises(CheckpointMismatchError, match=r"model\.similarity_rank"):
        load_weights(build_actor({**cfg, "similarity_rank": 2}, None, ONTO), path,
                     model_cfg={**cfg, "similarity_rank": 2})


@pytest.mark.parametrize("key,old", [("history_gate", False), ("similarity", False)])
def test_checkpoints_recording_a_removed_setting_load_unless_it_was_on(tmp_path, key, old):
    """issue #31 removed model.history_gate and model.similarity=cosine: a checkpoint that records the setting at
    today's network (e.g. ``history_gate: false``) loads; one trained with the removed network is refused, named."""
    actor = build_actor({}, None, ONTO)
    path = save_checkpoint(tmp_path / "old.pt", actor, model_cfg={}, vocab_cfg=None, ontology=ONTO)
    payload = load_checkpoint(path)
    for value, name in ((old, "kept.pt"), ({"history_gate": True, "similarity": "cosine"}[key], "removed.pt")):
        payload["model"][key] = value
        torch.save(payload, tmp_path / name)
    restored = policy_net(load_policy(tmp_path / "kept.pt"))
    assert all(torch.equal(v, policy_net(actor).state_dict()[k]) for k, v in restored.state_dict().items())
    load_weights(build_actor({}, None, ONTO), tmp_path / "kept.pt", model_cfg={})
    with pytest.raises(CheckpointMismatchError, match=rf"model\.{key}=.*removed from keys_rl \(issue #31"):
        load_policy(tmp_path / "removed.pt")
