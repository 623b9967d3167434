"""Tests of keys_rl.nn.episode_cache: EpisodeParamsCache acts like its actor (same actions, same log-probabilities)
with the network once per episode, its fast sampler and the logits it keeps for the loss."""

import pytest
import torch
from tensordict import TensorDict
from test_gcn import tiny_env

import keys_rl.masks
from keys_rl import SemanticMapEnv, keys as K
from keys_rl.masks import masked_exp
from keys_rl.nn import EpisodeParamsCache, FastGCNPolicyNet, GCNPolicyNet, inverse_cdf_sample, make_actor
from keys_rl.objectives import ReinforceLoss
from keys_rl.envs.rollout import EPISODE_STATIC_KEYS, rollout_episodes

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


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


def test_logits_kept_from_collection_give_the_recomputed_loss_and_gradients_exactly(tiny_world, vectors):
    """train() runs the network once per update: the wave's logits (with gradients) serve the loss."""
    env = SemanticMapEnv(batch_size=8, seed=5, world=tiny_world)
    actor = make_actor(FastGCNPolicyNet(vectors))
    loss_fn = ReinforceLoss(actor, gamma=0.5, baseline="batch_mean", entropy_coeff=0.01, episode_static=True)
    torch.manual_seed(5)
    cache = EpisodeParamsCache(actor, keep_graph=True)
    with torch.no_grad():
        ro = rollout_episodes(env, env.budget, cache, static_keys=(*EPISODE_STATIC_KEYS, K.LOGITS))
    kept = cache.graph_params.get(K.LOGITS)
    assert kept.requires_grad and not ro.get(K.LOGITS).requires_grad  # the rows sampled from a detached copy
    calls = []
    handle = actor.module[0].module.register_forward_hook(lambda *a: calls.append(1))
    res = []
    for reuse in (True, False):
        actor.zero_grad()
        td = ro.clone(False)
        if reuse:
            td.set(K.LOGITS, kept.unsqueeze(1).expand(-1, td.shape[1], -1))
        n = len(calls)
        out = loss_fn(td)
        res.append((out, len(calls) - n))
        (out["loss_objective"] + out["loss_entropy"]).backward(retain_graph=True)
        res[-1] += ([p.grad.clone() for p in actor.parameters()],)
    handle.remove()
    (a, calls_a, ga), (b, calls_b, gb) = res
    assert (calls_a, calls_b) == (0, 1)  # no forward pass in the loss when the logits are kept
    for key in a.keys():
        assert torch.equal(a[key], b[key]), key
    for x, y in zip(ga, gb):
        assert torch.equal(x, y)
    # handed over as [B] episode parameters (as train() does): the same loss and gradients, no forward pass
    actor.zero_grad()
    n = len(calls)
    out = loss_fn(ro, episode_params=cache.graph_params)
    (out["loss_objective"] + out["loss_entropy"]).backward()
    assert len(calls) == n
    for key in a.keys():
        torch.testing.assert_close(out[key], a[key], rtol=1e-6, atol=1e-7)
    for x, y in zip(ga, (p.grad for p in actor.parameters())):
        torch.testing.assert_close(x, y, rtol=1e-6, atol=1e-7)
    with pytest.raises(ValueError, match="episode_params must hold"):
        loss_fn(ro, episode_params=cache.graph_params[:4])


def test_cached_fast_sampler_draws_what_the_actor_draws(tiny_world, vectors):
    """EpisodeParamsCache samples without building MaskedCategorical: same actions, same log-probs."""
    env = SemanticMapEnv(batch_size=32, seed=2, world=tiny_world)
    actor = make_actor(GCNPolicyNet(vectors))
    outs = []
    for fast in (True, False):
        env.set_seed(2)
        torch.manual_seed(2)
        with torch.no_grad():
            outs.append(env.rollout(env.budget, EpisodeParamsCache(actor, fast_sample=fast), break_when_all_done=True))
    fast, plain = outs
    assert fast.shape == plain.shape
    assert torch.equal(fast["action"], plain["action"])  # the same uniform numbers give the same nodes
    torch.testing.assert_close(fast[K.SAMPLE_LOG_PROB], plain[K.SAMPLE_LOG_PROB], rtol=1e-5, atol=1e-5)
    assert bool(fast["action_mask"].gather(-1, fast["action"][..., None]).all())  # only allowed nodes


def fixed_logits_sampler(logits):
    """``(cache, step)``: an EpisodeParamsCache whose network always returns ``logits [R, N]``, and
    ``step(mask, t)``, the TensorDict of step ``t`` with ``mask`` as its action mask."""
    class Fixed(torch.nn.Module):
        def forward(self, x):
            return logits.clone()

    R = logits.shape[0]
    step = lambda mask, t: TensorDict({"x": torch.zeros(R), K.ACTION_MASK: mask,  # noqa: E731
                                       K.GOAL_COUNT: torch.full((R, 1), t)}, [R])
    return EpisodeParamsCache(make_actor(Fixed(), in_keys=["x"])), step


def test_fast_sampler_falls_back_to_the_exact_softmax_where_its_weights_cannot_serve():
    """Weights exp(logits - max) on the first mask: rows whose later mask leaves that support, or whose
    remaining weights underflow to 0, are drawn from the exact masked softmax (same law, same uniforms)."""
    logits = torch.tensor([[0.0, -200.0, -201.0, 5.0], [1.0, 2.0, 3.0, 4.0], [0.5, 0.1, -0.3, 0.2]])
    cache, td = fixed_logits_sampler(logits)
    first = torch.tensor([[True, True, True, False], [True, True, False, False], [True, True, True, True]])
    later = torch.tensor([[False, True, True, False],  # only the underflowing nodes left: weights sum to 0
                          [True, False, True, False],  # node 2 was not in the first mask
                          [True, False, True, True]])  # an ordinary step
    cache(td(first, 0))
    torch.manual_seed(0)
    draws = torch.stack([cache(td(later, 1))[K.ACTION] for _ in range(4000)])
    assert bool(later.gather(1, draws.T).all())  # never a masked node
    exact = torch.softmax(logits.masked_fill(~later, float("-inf")), -1)
    freq = torch.stack([torch.bincount(draws[:, r], minlength=4) for r in range(3)]).float() / len(draws)
    torch.testing.assert_close(freq, exact, atol=0.03, rtol=0)
    out = cache(td(later, 1))
    torch.testing.assert_close(out[K.SAMPLE_LOG_PROB], exact.gather(1, out[K.ACTION][:, None]).log().squeeze(1))


def test_fast_sampler_on_the_support_prefix_draws_the_full_rows_nodes_and_widens_for_masks_past_it():
    """Per step the sampler covers the columns up to the first mask's last allowed one (poses come first): the
    same draws as over every column; a later mask that allows a column past that width gets the exact softmax."""
    torch.manual_seed(1)
    logits = torch.randn(64, 12)
    cache, td = fixed_logits_sampler(logits)
    first = torch.zeros(64, 12, dtype=torch.bool)
    first[:, :7] = torch.rand(64, 7) < 0.7
    first[:, 0] = True  # every row has a node; no row allows a column past 6
    torch.manual_seed(5)
    got = cache(td(first, 0))[K.ACTION]
    assert cache._weights[2] == first.nonzero()[:, 1].max() + 1 < 12  # the narrowed path ran
    torch.manual_seed(5)
    assert torch.equal(got, inverse_cdf_sample(masked_exp(logits, first)[0]))  # all 12 columns, same uniforms
    later = first.clone()
    later[3, 11] = True  # past the width, outside the support
    torch.manual_seed(0)
    draws = torch.stack([cache(td(later, 1))[K.ACTION][3] for _ in range(3000)])
    exact = torch.softmax(logits[3].masked_fill(~later[3], float("-inf")), -1)
    freq = torch.bincount(draws, minlength=12).float() / len(draws)
    torch.testing.assert_close(freq, exact, atol=0.03, rtol=0)
    assert freq[11] > 0 or exact[11] < 1e-3


def test_fast_sampler_gives_a_row_the_same_draw_and_log_prob_whatever_the_other_rows():
    """A row's action and action_log_prob do not depend on how wide the other rows' supports are (an agent of a
    stack, beside agents on other maps, samples exactly as its single run)."""
    torch.manual_seed(3)
    logits = torch.randn(65, 300) * 3
    mask = torch.zeros(65, 300, dtype=torch.bool)
    mask[:64, :150] = torch.rand(64, 150) < 0.8
    mask[:, 0] = True
    mask[64] = True  # one more row whose support spans every column

    def draw(rows):
        cache, td = fixed_logits_sampler(logits[:rows])
        torch.manual_seed(11)
        out = cache(td(mask[:rows], 0))
        return out[K.ACTION], out[K.SAMPLE_LOG_PROB], cache._weights[2]

    narrow, wide = draw(64), draw(65)
    assert narrow[2] == 150 and wide[2] == 300
    assert torch.equal(narrow[0], wide[0][:64])
    assert torch.equal(narrow[1], wide[1][:64])


def test_the_samplers_accelerator_path_draws_what_its_cpu_path_draws(monkeypatch):
    """Off the CPU the fast sampler checks row by row over every column, never narrowing or reading a flag on the
    host: the same actions and log-probabilities, fallback rows (mask outside the support, underflow) included."""
    logits = torch.tensor([[0.0, -200.0, -201.0, 5.0, 1.0], [1.0, 2.0, 3.0, 4.0, 0.0], [0.5, 0.1, -0.3, 0.2, 0.0]])
    first = torch.tensor([[True, True, True, False, False], [True, True, False, False, False],
                          [True, True, True, True, False]])
    steps = [first, torch.tensor([[False, True, True, False, False], [True, False, True, False, False],
                                  [True, False, True, True, False]]),  # underflow, outside the support, ordinary
             torch.tensor([[True, False, False, False, False], [True, True, False, False, False],
                           [False, False, True, True, True]])]  # ordinary, ordinary, past the support's width
    outs = []
    for cheap in (True, False):
        monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", cheap)
        cache, td = fixed_logits_sampler(logits)
        torch.manual_seed(4)
        outs.append([cache(td(mask, t)).select(K.ACTION, K.SAMPLE_LOG_PROB).clone() for t, mask in enumerate(steps)
                     for _ in range(1 if t == 0 else 200)])
        assert cache._weights[2] == (4 if cheap else 5)  # the CPU path narrowed to the first mask's width
    for cpu, accelerator in zip(*outs):
        assert torch.equal(cpu[K.ACTION], accelerator[K.ACTION])
        assert torch.equal(cpu[K.SAMPLE_LOG_PROB], accelerator[K.SAMPLE_LOG_PROB])


def test_the_cache_in_waves_mode_refuses_a_new_episode_it_was_not_told_about(tiny_world, vectors):
    env = SemanticMapEnv(batch_size=4, seed=0, world=tiny_world)
    cache = EpisodeParamsCache(make_actor(GCNPolicyNet(vectors)), waves=True)
    with torch.no_grad():
        td = cache(env.reset())
        cache(env.step(td)["next"])  # continues the wave
        cache.reset_cache()
        cache(env.reset())  # a new wave, announced
        with pytest.raises(RuntimeError, match="reset_cache"):
            cache(env.reset())  # a new wave, not announced


@pytest.mark.parametrize("share", [0.1, 0.5, 0.8])
def test_fast_sampler_draws_only_the_rows_in_play_with_the_whole_batchs_numbers(share):
    """With TorchRL's "_step" marking at most PLAYING_SHARE of the rows, the rows in play get exactly the draws and
    log-probabilities of sampling every row (from the same uniform numbers, which are drawn for every row, so the
    random stream moves on alike); the rows out of play get action 0 and log-probability 0."""
    from keys_rl.nn.episode_cache import PLAYING_SHARE

    torch.manual_seed(2)
    R, N = 40, 30
    logits = torch.randn(R, N) * 2
    first = torch.rand(R, N) < 0.6
    first[:, 0] = True
    later = first & (torch.rand(R, N) < 0.8)
    later[:, 0] = True
    later[3] = False
    later[3, 7] = True  # outside the first mask: this row takes the exact-softmax fallback
    playing = torch.rand(R) < share
    playing[3] = True
    outs, after = [], []
    for step in (None, playing):
        cache, td = fixed_logits_sampler(logits)
        cache(td(first, 0))
        torch.manual_seed(7)
        t = td(later, 1)
        if step is not None:
            t.set("_step", step)
        outs.append(cache(t).select(K.ACTION, K.SAMPLE_LOG_PROB))
        after.append(torch.rand(3))
    full, part = outs
    assert torch.equal(after[0], after[1])  # the same numbers drawn
    assert torch.equal(part[K.ACTION][playing], full[K.ACTION][playing])
    assert torch.equal(part[K.SAMPLE_LOG_PROB][playing], full[K.SAMPLE_LOG_PROB][playing])
    if int(playing.sum()) <= PLAYING_SHARE * R:  # the rows out of play were not drawn
        assert not part[K.ACTION][~playing].any() and not part[K.SAMPLE_LOG_PROB][~playing].any()
    else:  # too many in play: every row is drawn
        assert torch.equal(part[K.ACTION], full[K.ACTION])
