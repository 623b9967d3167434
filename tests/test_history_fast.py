"""The fast network's history shortcut (keys_rl/nn/history_delta.py): the same logits, gradients and loss as the reference."""

import pytest
import torch
from torchrl.envs import TransformedEnv

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.envs import HistoryFeatures
from keys_rl.nn import FastGCNPolicyNet, GCNPolicyNet, make_actor
from keys_rl.nn.gcn import gcn_norm
from keys_rl.nn.history_delta import history_messages
from keys_rl.objectives import ReinforceLoss
from keys_rl.envs.rollout import rollout_episodes
from keys_rl.world import class_vectors, visible_from

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels

WORLD = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
MAP_KEYS = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK)


def _nets(env, **kw):
    torch.manual_seed(0)
    ref = GCNPolicyNet(class_vectors(env.ontology.classes), history=True, **kw)
    fast = FastGCNPolicyNet(ref.class_vectors, history=True, **kw)
    fast.load_state_dict(ref.state_dict())
    return ref, fast


def _env(batch=6, fresh=False, distance=False, window=None):
    return TransformedEnv(SemanticMapEnv(batch_size=batch, seed=0, world=WORLD, start_pose="random",
                                         fresh_layouts=fresh), HistoryFeatures(distance=distance, window=window))


def test_history_messages_are_the_dense_normalised_adjacency_times_the_history():
    env = _env(batch=4, fresh=True)
    td = env.rollout(5, break_when_any_done=False)[:, -1]
    B, N = td[K.NODE_CLASS].shape
    norm = gcn_norm(td[K.EDGE_INDEX], td[K.EDGE_MASK], N)
    entry, to, frm, weight = history_messages(td[K.HISTORY], torch.arange(B), *norm)
    tgt, src, w, self_w = norm
    dense = torch.zeros(B * N, B * N).index_put_((tgt, src), w, accumulate=True)
    dense += torch.diag(self_w)
    h = td[K.HISTORY].reshape(B * N, -1)
    expected = dense @ h
    got = torch.zeros_like(expected).index_add_(0, to, h[entry][frm] * weight[:, None])
    torch.testing.assert_close(got, expected)
    reached = torch.zeros(B * N, dtype=torch.bool)
    reached[to] = True  # every node with a nonzero history term is reached (the others keep the memoryless logits)
    assert bool(reached[(dense[:, h.ne(0).any(-1)] != 0).any(-1)].all()) and 0 < int(reached.sum()) < B * N
    # rows sharing one map: the map's edges serve every row (inverse 0)
    shared = gcn_norm(td[K.EDGE_INDEX][:1], td[K.EDGE_MASK][:1], N)
    one = td[K.HISTORY][:1].expand(3, N, -1)
    e1, t1, f1, w1 = history_messages(one, torch.zeros(3, dtype=torch.long), *shared)
    assert sorted((t1 % N)[t1 < N].tolist()) == sorted((to[to < N]).tolist())


@pytest.mark.parametrize("fresh, distance, window", [(False, False, None), (True, False, None), (False, True, None),
                                                     (False, True, 3.0), (True, True, 3.0)])
@pytest.mark.parametrize("dedup_nodes", [False, True])
def test_one_layer_fast_net_with_history_equals_the_reference(fresh, distance, window, dedup_nodes):
    env = _env(fresh=fresh, distance=distance, window=window)
    ref, fast = _nets(env)  # the paper's one GCN layer: the shortcut's case
    fast.dedup_nodes = dedup_nodes  # the memoryless part's MLP once per distinct embedding
    td = env.rollout(6, make_actor(fast), break_when_any_done=False)
    assert td[K.HISTORY][:, 1:].any()
    args, mask, hist = [td[k] for k in MAP_KEYS], td[K.ACTION_MASK], td[K.HISTORY]
    a, b = ref(*args, None, history=hist), fast(*args, None, history=hist)
    torch.testing.assert_close(a[mask], b[mask], atol=1e-5, rtol=1e-5)
    assert bool((b[~mask] == 0).all())
    ga = torch.autograd.grad((a[mask] * torch.linspace(-1, 1, int(mask.sum()))).sum(), list(ref.parameters()))
    gb = torch.autograd.grad((b[mask] * torch.linspace(-1, 1, int(mask.sum()))).sum(), list(fast.parameters()))
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, atol=1e-4, rtol=1e-4)
    # done rows are skipped (logits 0), the others unchanged
    done = torch.zeros(*mask.shape[:-1], 1, dtype=torch.bool)
    done[0] = True
    c = fast(*args, done, history=hist)
    assert bool((c[0] == 0).all())
    torch.testing.assert_close(c[1:][mask[1:]], b[1:][mask[1:]], atol=1e-6, rtol=1e-6)


def test_the_mlp_runs_once_per_map_and_target_plus_the_nodes_the_history_reaches():
    env = _env(batch=8)
    ref, fast = _nets(env)
    td = env.rollout(4, make_actor(fast), break_when_any_done=False)[:, -1]
    rows = []
    hook = fast.mlp[1].register_forward_hook(lambda m, i, o: rows.append(i[0].reshape(-1, i[0].shape[-1]).shape[0]))
    args, mask = [td[k] for k in MAP_KEYS], td[K.ACTION_MASK]
    fast(*args, None, history=td[K.HISTORY])
    hook.remove()
    # one fixed layout: one (map, target) pair per target, run once on the union of its rows' masks
    unions = torch.stack([mask[td[K.TARGET] == t].any(0) for t in torch.unique(td[K.TARGET])])
    shared = unions.shape[0] * int(unions.sum(-1).max())
    # then the allowed nodes whose closed neighbourhood holds a nonzero history row, once each
    nonzero, (src, dst) = td[K.HISTORY].ne(0).any(-1), td[K.EDGE_INDEX].unbind(1)
    near = nonzero | visible_from(nonzero, src, dst, td[K.EDGE_MASK]) | visible_from(nonzero, dst, src, td[K.EDGE_MASK])
    reached = int((near & mask).sum())
    assert sum(rows) == shared + reached
    assert 0 < reached < int(mask.sum())  # the history reaches some allowed nodes, not all: the shortcut shows


def test_reinforce_loss_with_the_fast_history_net_equals_the_reference():
    env = _env(batch=6)
    ref, fast = _nets(env)
    torch.manual_seed(1)
    with torch.no_grad():
        td = rollout_episodes(env, env.base_env.budget, make_actor(fast))
    grads = []
    for net in (ref, fast):
        loss = ReinforceLoss(make_actor(net), baseline="batch_mean", entropy_coeff=0.01, episode_static=False)
        out = loss(td)
        total = out["loss_objective"] + out["loss_entropy"]
        grads.append((total.detach(), torch.autograd.grad(total, list(net.parameters()))))
    torch.testing.assert_close(grads[0][0], grads[1][0], atol=1e-5, rtol=1e-5)
    for x, y in zip(grads[0][1], grads[1][1]):
        torch.testing.assert_close(x, y, atol=1e-4, rtol=1e-4)
