"""Tests of keys_rl.objectives.log_prob: each shortcut equals the reference MaskedCategorical log_prob/entropy."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.nn import EpisodeParamsCache, FastGCNPolicyNet, GCNPolicyNet, make_actor, masked_categorical_keys
from keys_rl.objectives.log_prob import (broadcast_params, dist_log_prob_entropy, episode_log_prob_entropy,
                                         episode_params, masked_log_prob_entropy, per_step_params,
                                         static_log_prob_entropy, step_log_prob_entropy)
from keys_rl.objectives.returns import valid_steps
from keys_rl.envs.rollout import EPISODE_STATIC_KEYS, rollout_episodes

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def rollout_of(tiny_world, vectors, seed=2):
    torch.manual_seed(seed)
    env = SemanticMapEnv(batch_size=8, seed=seed, world=tiny_world)
    actor = make_actor(FastGCNPolicyNet(vectors))  # the training network: logits only where the mask allows
    with torch.no_grad():
        ro = env.rollout(env.budget, actor, break_when_all_done=True)
    return actor, ro, valid_steps(ro["next", K.DONE])


def shrinking_masks(B=6, T=5, N=12, seed=0):
    """``[B, N]`` logits (with gradients), ``[B, T, N]`` masks that only lose nodes, allowed ``[B, T]`` actions."""
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(B, N, generator=g, requires_grad=True)
    mask = torch.ones(B, T, N, dtype=torch.bool)
    mask[:, 0] = torch.rand(B, N, generator=g) < 0.8
    mask[:, 0, 0] = True
    for t in range(1, T):
        mask[:, t] = mask[:, t - 1] & (torch.rand(B, N, generator=g) < 0.85)
        mask[:, t, 0] = True
    action = torch.multinomial(mask.reshape(-1, N).float(), 1, generator=g).reshape(B, T)
    return logits, mask, action


def test_masked_log_prob_entropy_equals_masked_categorical_with_gradients():
    logits, mask, action = shrinking_masks()
    rows, m, a = logits[:, None].expand_as(mask).reshape(-1, mask.shape[-1]), mask.reshape(-1, mask.shape[-1]), \
        action.reshape(-1)
    ours = masked_log_prob_entropy(rows, m, a, entropy_grad=True)
    dist = MaskedCategorical(logits=rows, mask=m)
    ref = (dist.log_prob(a), dist.entropy())
    for x, y in zip(ours, ref):
        torch.testing.assert_close(x, y)
        gx, = torch.autograd.grad(x.sum(), logits, retain_graph=True)
        gy, = torch.autograd.grad(y.sum(), logits, retain_graph=True)
        torch.testing.assert_close(gx, gy)


def test_episode_normalisers_equal_the_per_step_softmax_with_gradients():
    logits, mask, action = shrinking_masks()
    valid = torch.ones(action.shape, dtype=torch.bool)
    valid[0, 3:] = valid[2, 1:] = False
    ours = episode_log_prob_entropy(logits, mask, action, valid, entropy_grad=True)
    row = valid.nonzero()[:, 0]
    ref = masked_log_prob_entropy(logits[row], mask[valid], action[valid], entropy_grad=True)
    for x, y in zip(ours, ref):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
        gx, = torch.autograd.grad(x.sum(), logits, retain_graph=True)
        gy, = torch.autograd.grad(y.sum(), logits, retain_graph=True)
        torch.testing.assert_close(gx, gy, rtol=1e-5, atol=1e-6)


def test_episode_normalisers_decline_what_they_cannot_compute():
    logits, mask, action = shrinking_masks()
    valid = torch.ones(action.shape, dtype=torch.bool)
    grown = mask.clone()
    grown[1, 2] = True  # a step allows a node the first step did not: outside the first mask's support
    assert not grown[1, 0].all()
    assert episode_log_prob_entropy(logits, grown, action, valid, entropy_grad=False) is None
    far = logits.detach().clone()
    far[:, 0] = 200.0  # the rest underflows against it: a step without node 0 has a normaliser of 0
    gone = mask.clone()
    gone[:, 1:, 0] = False
    gone[:, 1:, 1] = True
    gone[:, 0, 1] = True
    assert episode_log_prob_entropy(far, gone, action.clamp_min(1), valid, entropy_grad=False) is None
    assert episode_log_prob_entropy(logits, mask.float(), action, valid, entropy_grad=False) is None


def test_episode_params_broadcast_equal_the_network_at_every_step(tiny_world, vectors):
    actor, ro, valid = rollout_of(tiny_world, vectors)
    ref = per_step_params(actor, ro, valid)
    episode = episode_params(actor, ro)
    assert episode[1] == [K.LOGITS] and episode[0].batch_size == ro.batch_size[:1]
    steps = broadcast_params(actor, ro, valid, episode)
    mask = ref[K.ACTION_MASK]
    assert torch.equal(steps[K.ACTION_MASK], mask)
    # the GCN writes logits only on the nodes the mask allows: the distributions agree there
    torch.testing.assert_close(steps[K.LOGITS][mask], ref[K.LOGITS][mask])
    assert not torch.equal(steps[K.LOGITS], ref[K.LOGITS])  # the first step's mask is wider than later ones
    action = ro[K.ACTION][valid]
    plain = dist_log_prob_entropy(actor, ref, action, entropy_grad=False)
    for ours in (step_log_prob_entropy(actor, steps, action, entropy_grad=False),
                 static_log_prob_entropy(actor, ro, valid, ro[K.ACTION], episode, entropy_grad=False)):
        for x, y in zip(ours, plain):
            torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)


def test_episode_params_use_what_the_collection_kept_or_was_given(tiny_world, vectors):
    env = SemanticMapEnv(batch_size=8, seed=5, world=tiny_world)
    actor = make_actor(GCNPolicyNet(vectors))
    cache = EpisodeParamsCache(actor, keep_graph=True)
    torch.manual_seed(5)
    with torch.no_grad():
        ro = rollout_episodes(env, env.budget, cache, static_keys=(*EPISODE_STATIC_KEYS, K.LOGITS))
    given = cache.graph_params
    params, static = episode_params(actor, ro, given)
    assert params is given and static == [K.LOGITS]
    with pytest.raises(ValueError, match="episode_params must hold"):
        episode_params(actor, ro, given[:4])
    kept = ro.clone()
    kept.set(K.LOGITS, given[K.LOGITS][:, None].expand(*ro.shape, -1))  # stored with gradients
    params, _ = episode_params(actor, kept)
    assert params[K.LOGITS].requires_grad
    torch.testing.assert_close(params[K.LOGITS], given[K.LOGITS])
    recomputed, _ = episode_params(actor, ro)  # the stored logits are detached: the network runs on the first step
    torch.testing.assert_close(recomputed[K.LOGITS], given[K.LOGITS])


def test_step_log_prob_entropy_fused_or_by_the_distribution():
    """The GCN actor's MaskedCategorical takes the fused softmax; another distribution its own methods."""
    actor = make_actor(GCNPolicyNet(torch.zeros(3, 2)))
    logits, mask, action = shrinking_masks()
    M, N = mask.shape[0] * mask.shape[1], mask.shape[-1]
    params = TensorDict({K.LOGITS: logits[:, None].expand_as(mask).reshape(M, N), K.ACTION_MASK: mask.reshape(M, N)},
                        batch_size=[M])
    fused = step_log_prob_entropy(actor, params, action.reshape(-1), entropy_grad=False)
    for x, y in zip(fused, dist_log_prob_entropy(actor, params, action.reshape(-1), entropy_grad=False)):
        torch.testing.assert_close(x, y)
    plain = ProbabilisticActor(TensorDictModule(torch.nn.Identity(), in_keys=["obs"], out_keys=[K.LOGITS]),
                               in_keys=[K.LOGITS], out_keys=[K.ACTION], distribution_class=torch.distributions.Categorical)
    assert masked_categorical_keys(plain) is None
    unmasked = params.select(K.LOGITS)
    ours = step_log_prob_entropy(plain, unmasked, action.reshape(-1), entropy_grad=False)
    ref = torch.distributions.Categorical(logits=unmasked[K.LOGITS])
    torch.testing.assert_close(ours[0], ref.log_prob(action.reshape(-1)))
    torch.testing.assert_close(ours[1], ref.entropy())
