"""Exactness of the throughput optimisations: each fast path against its plain version."""

import pytest
import torch

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.nn import GCNPolicyNet, layout_groups
from keys_rl.world import Ontology
from keys_rl.world import class_vectors


@pytest.fixture(scope="module")
def vectors():
    return class_vectors(list(Ontology.load("paper").classes))


def mixed_batch(tiny_world, rows=(0, 1, 0, 2, 1, 0)):
    """A batch whose rows repeat three distinct maps (rows index the maps)."""
    env = SemanticMapEnv(batch_size=3, seed=0, world=tiny_world, fresh_layouts=True)
    td = env.reset()
    return td[torch.tensor(rows)]


def obs(td):
    return td[K.NODE_CLASS], td[K.EDGE_INDEX], td[K.EDGE_MASK]


def test_layout_groups_finds_exactly_the_repeated_maps(tiny_world):
    td = mixed_batch(tiny_world)
    first, inverse = layout_groups(*obs(td))
    assert first.numel() == 3
    for t in obs(td):
        assert torch.equal(t[first][inverse], t)
    # rows in the same group are the rows built from the same map
    assert torch.equal(inverse[None] == inverse[:, None],
                       torch.tensor([0, 1, 0, 2, 1, 0])[None] == torch.tensor([0, 1, 0, 2, 1, 0])[:, None])
    fixed = td[torch.tensor([1, 1, 1, 1])]
    first, inverse = layout_groups(*obs(fixed))
    assert first.tolist() == [0] and inverse.tolist() == [0, 0, 0, 0]
    assert layout_groups(*obs(td[torch.tensor([0, 1, 3])])) is None  # all distinct
    assert layout_groups(*obs(td[:1])) is None
    # one differing padding-free entry is enough to separate two rows
    nc, ei, em = (t.clone() for t in obs(fixed))
    nc[2, 0] += 1
    first, inverse = layout_groups(nc, ei, em)
    assert first.numel() == 2 and inverse[2] != inverse[0] and len(set(inverse.tolist())) == 2


@pytest.mark.parametrize("channels", [[64], [16, 8]])
def test_dedup_embedding_and_gradients_equal_the_plain_computation(tiny_world, vectors, channels):
    torch.manual_seed(0)
    td = mixed_batch(tiny_world)
    net = GCNPolicyNet(vectors, gcn_channels=channels)
    B, N = td[K.NODE_CLASS].shape
    full = [net.embed(*obs(td), dedup=d) for d in (True, False)]
    torch.testing.assert_close(full[0], full[1], rtol=1e-6, atol=1e-7)
    # selected rows with filler slots (repeated ids), as forward packs them
    mask = td[K.ACTION_MASK]
    rows = torch.where(mask, torch.arange(B)[:, None] * N + torch.arange(N), 0).reshape(-1)
    used = mask.reshape(-1)
    part = [net.embed(*obs(td), rows, used, dedup=d)[used] for d in (True, False)]
    torch.testing.assert_close(part[0], part[1], rtol=1e-6, atol=1e-7)
    # logits and gradients through the shared embedding
    grads, logits = [], []
    weight = torch.randn(B, N)
    for d in (True, False):
        net.zero_grad()
        net.dedup_layouts = d
        out = net(*obs(td), td[K.TARGET], mask)
        (out * weight).sum().backward()
        logits.append(out.detach())
        grads.append({k: p.grad.clone() for k, p in net.named_parameters()})
    net.dedup_layouts = True
    torch.testing.assert_close(logits[0], logits[1], rtol=1e-6, atol=1e-6)
    for k in grads[0]:
        torch.testing.assert_close(grads[0][k], grads[1][k], rtol=1e-5, atol=1e-6)
    assert any(g.abs().sum() > 0 for g in grads[0].values())


def test_rows_sharing_map_and_target_get_the_plain_logits_and_gradients(tiny_world, vectors):
    torch.manual_seed(1)
    td = mixed_batch(tiny_world, rows=(0, 0, 0, 1, 1, 2, 0, 1))
    target = td[K.TARGET].clone()
    target[1] = target[0] + 1 if target[0] + 1 < len(vectors) else target[0] - 1  # same map, other target
    mask = td[K.ACTION_MASK].clone()
    mask[2, torch.nonzero(mask[2])[:3, 0]] = False  # same map and target as row 0, fewer allowed nodes
    net = GCNPolicyNet(vectors)
    weight = torch.randn(mask.shape)
    res = []
    for d in (True, False):
        net.zero_grad()
        net.dedup_layouts = d
        out = net(*obs(td), target, mask)
        (out * weight).sum().backward()
        res.append((out.detach(), {k: p.grad.clone() for k, p in net.named_parameters()}))
    net.dedup_layouts = True
    torch.testing.assert_close(res[0][0], res[1][0], rtol=1e-6, atol=1e-6)
    assert bool((res[0][0][~mask] == 0).all())  # 0 outside each row's own mask, as documented
    for k in res[0][1]:
        torch.testing.assert_close(res[0][1][k], res[1][1][k], rtol=1e-5, atol=1e-6)


def test_one_map_as_broadcast_views_gets_the_plain_logits_and_gradients(tiny_world, vectors):
    # a fixed-layout env hands out its map as stride-0 views; the network's one-map shortcuts must give what
    # the same batch gives as contiguous copies, and what propagating every row on its own gives
    torch.manual_seed(2)
    env = SemanticMapEnv(batch_size=8, seed=0, world=tiny_world)
    td = env.reset()
    assert td[K.NODE_CLASS].stride(0) == 0 and td[K.EDGE_INDEX].stride(0) == 0  # the premise: broadcast views
    first, inverse = layout_groups(*obs(td))
    assert first.tolist() == [0] and inverse.tolist() == [0] * 8
    changed = [t.clone() for t in obs(td)]
    changed[1][5, 0, 0] = (changed[1][5, 0, 0] + 1) % td[K.NODE_CLASS].shape[1]  # one edge of row 5 differs
    assert layout_groups(*changed)[0].numel() == 2
    net = GCNPolicyNet(vectors)
    weight = torch.randn(td[K.ACTION_MASK].shape)
    res = []
    for maps, dedup in ((obs(td), True), ([t.contiguous() for t in obs(td)], True), (obs(td), False)):
        net.zero_grad()
        net.dedup_layouts = dedup
        out = net(*maps, td[K.TARGET], td[K.ACTION_MASK])
        (out * weight).sum().backward()
        res.append((out.detach(), {k: p.grad.clone() for k, p in net.named_parameters()}))
    net.dedup_layouts = True
    for other in res[1:]:
        torch.testing.assert_close(res[0][0], other[0], rtol=1e-6, atol=1e-6)
        for k in res[0][1]:
            torch.testing.assert_close(res[0][1][k], other[1][k], rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("fixed", [True, False])
def test_the_network_looks_for_shared_maps_once_per_forward_pass(tiny_world, vectors, fixed, monkeypatch):
    import keys_rl.nn.gcn as M

    td = SemanticMapEnv(batch_size=6, seed=0, world=tiny_world).reset() if fixed else mixed_batch(tiny_world)
    calls = []
    monkeypatch.setattr(M, "layout_groups", lambda *a: calls.append(1) or layout_groups(*a))
    net = GCNPolicyNet(vectors)
    out = net(*obs(td), td[K.TARGET], td[K.ACTION_MASK])
    assert len(calls) == 1  # the pairs' representatives and their embedding reuse the groups found
    net.dedup_layouts = False
    torch.testing.assert_close(out, net(*obs(td), td[K.TARGET], td[K.ACTION_MASK]), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("privileged,policy_kind", [(False, "cache"), (True, "cache"), (False, "random"),
                                                    (True, "short")])
def test_rollout_episodes_equals_env_rollout(tiny_world, vectors, privileged, policy_kind):
    from keys_rl.nn import EpisodeParamsCache, make_actor
    from keys_rl.rollout import EPISODE_STATIC_KEYS, rollout_episodes

    env = SemanticMapEnv(batch_size=6, seed=0, world=tiny_world, fresh_layouts=True, privileged=privileged)
    static = (*EPISODE_STATIC_KEYS, K.LOGITS)  # the cache's logits are fixed within an episode, as in train()
    actor = make_actor(GCNPolicyNet(vectors))
    steps = 3 if policy_kind == "short" else env.budget  # "short": the rollout ends at max_steps, rows still playing
    outs = []
    for fast in (True, False):
        env.set_seed(3)
        torch.manual_seed(3)
        with torch.no_grad():
            policy = None if policy_kind == "random" else EpisodeParamsCache(actor)
            keys = static if policy is not None else EPISODE_STATIC_KEYS
            outs.append(rollout_episodes(env, steps, policy, static_keys=keys) if fast else
                        env.rollout(steps, policy, break_when_all_done=True, auto_reset=True))
    fast, plain = outs
    assert fast.shape == plain.shape and fast.shape[1] > 1 and fast.names == plain.names
    if policy_kind == "short":
        assert fast.shape[1] == steps and not plain[("next", "done")][:, -1].all()
    else:
        played = plain[("next", "done")].squeeze(-1).long().cumsum(1).eq(0).sum(1)
        assert played.min() < played.max()  # rows ended at different steps: the masks of done rows are repeated
    assert set(fast.keys(True, True)) == set(plain.keys(True, True))
    for key in plain.keys(True, True):
        assert torch.equal(fast.get(key), plain.get(key)), key
    assert fast.get(K.NODE_CLASS).stride(1) == 0  # stored once
    if policy_kind != "random":
        assert fast.get(K.LOGITS).stride(1) == 0


def test_rollout_episodes_refuses_a_static_key_that_changes(tiny_world):
    from keys_rl.rollout import rollout_episodes

    env = SemanticMapEnv(batch_size=2, seed=0, world=tiny_world)
    with pytest.raises(RuntimeError, match="changed within an episode"):
        rollout_episodes(env, env.budget, static_keys=(K.ACTION_MASK,))


@pytest.mark.parametrize("change", ["extra", "missing"])
def test_rollout_episodes_refuses_steps_whose_entries_differ_from_the_first(tiny_world, change):
    from keys_rl.rollout import rollout_episodes

    class Drifting(SemanticMapEnv):  # from the second step on, the observation gains or loses an entry
        def _step(self, tensordict):
            out = super()._step(tensordict)
            if int(self._state[K.STEP_COUNT].max()) >= 2:
                out = out.exclude(K.STEP_COUNT) if change == "missing" else out.set("debug", out.get(K.DONE).clone())
            return out

    env = Drifting(batch_size=4, seed=0, world=tiny_world, mask_visited=True)
    with pytest.raises(RuntimeError, match="missing at step 1" if change == "missing" else "'debug'.* not in the first"):
        rollout_episodes(env, env.budget)


def test_inverse_cdf_sampler_draws_from_the_masked_categorical():
    from keys_rl.nn import InverseCDFMaskedCategorical

    torch.manual_seed(0)
    logits = torch.tensor([0.3, -1.0, 2.0, 0.0, 0.7, 5.0])
    mask = torch.tensor([True, True, False, True, True, False])
    n = 200_000
    dist = InverseCDFMaskedCategorical(logits=logits.expand(n, -1), mask=mask.expand(n, -1))
    draws = dist.sample()
    assert draws.shape == (n,)
    freq = torch.bincount(draws, minlength=6).double() / n
    p = torch.softmax(logits.masked_fill(~mask, float("-inf")), -1).double()
    assert bool((freq[~mask] == 0).all())
    assert bool(((freq - p).abs() <= 5 * (p * (1 - p) / n).sqrt() + 1e-12).all()), (freq, p)
    # the draw is the inverse CDF of one uniform per row
    small = InverseCDFMaskedCategorical(logits=torch.randn(50, 6), mask=mask.expand(50, -1))
    torch.manual_seed(1)
    got = small.sample()
    torch.manual_seed(1)
    u = torch.rand(50, 1)
    cdf = small.probs.cumsum(-1)
    expected = (cdf <= u * cdf[:, -1:]).sum(-1)
    assert torch.equal(got, expected)
    # same log_prob as the plain MaskedCategorical; other sample shapes fall back
    from torchrl.modules import MaskedCategorical

    plain = MaskedCategorical(logits=small.logits, mask=mask.expand(50, -1))
    torch.testing.assert_close(small.log_prob(got), plain.log_prob(got))
    assert small.sample((3,)).shape == (3, 50)


def test_inverse_cdf_sampler_never_draws_a_trailing_masked_outcome(monkeypatch):
    from keys_rl.nn import InverseCDFMaskedCategorical

    mask = torch.tensor([[True, True, False, False], [False, True, True, False]])
    dist = InverseCDFMaskedCategorical(logits=torch.zeros(2, 4), mask=mask)
    ones = torch.ones
    monkeypatch.setattr(torch, "rand", lambda *shape, **kw: ones(*shape, **kw))  # u = 1: past the end
    assert dist.sample().tolist() == [1, 2]


def test_masked_sums_in_blocks_and_outside_equal_the_plain_expressions(monkeypatch):
    import keys_rl.masks as M

    g = torch.Generator().manual_seed(0)
    mask = torch.rand(7, 3, 11, generator=g) > 0.4
    values = torch.randn(7, 11, 2, generator=g, requires_grad=True)
    weight = torch.randn(7, 3, 2, generator=g)
    res = []
    for chunk in (M._CHUNK_BYTES, 3 * 11 * 4 * 2):  # one product; blocks of 2 rows (the last block: 1 row)
        monkeypatch.setattr(M, "_CHUNK_BYTES", chunk)
        values.grad = None
        out = M.masked_sums(mask, values)
        (out * weight).sum().backward()
        res.append((out.detach(), values.grad.clone()))
    values.grad = None
    plain = torch.bmm(mask.float(), values)
    (plain * weight).sum().backward()
    for out, grad in res:
        torch.testing.assert_close(out, plain.detach(), rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(grad, values.grad, rtol=1e-6, atol=1e-6)
    support = torch.rand(7, 1, 11, generator=g) > 0.5
    assert torch.equal(M.outside(mask, support), mask & ~support)


@pytest.mark.parametrize("path", ["episode", "episode_blocks", "per_step"])
@pytest.mark.parametrize("entropy_coeff", [0.0, 0.05])
def test_reinforce_log_prob_and_entropy_shortcut_equal_the_distribution_methods(tiny_world, vectors, entropy_coeff,
                                                                                path, monkeypatch):
    """Both shortcuts (per-episode normalisers by bmm, also in row blocks; fused softmax per valid step)
    against MaskedCategorical."""
    import keys_rl.masks as M
    from keys_rl.nn import make_actor
    from keys_rl.objectives import ReinforceLoss

    if path == "episode_blocks":  # masked_sums one row at a time (blocks, as for a large stack of agents)
        monkeypatch.setattr(M, "_CHUNK_BYTES", 1)

    torch.manual_seed(4)
    env = SemanticMapEnv(batch_size=8, seed=4, world=tiny_world, fresh_layouts=True)
    actor = make_actor(GCNPolicyNet(vectors))
    with torch.no_grad():
        ro = env.rollout(env.budget, actor, break_when_all_done=True)
    if path == "per_step":
        monkeypatch.setattr(ReinforceLoss, "_episode_log_prob_entropy", lambda *a: None)
    res = []
    for shortcut in (True, False):
        if not shortcut:
            def plain(self, td, valid, action, given=None):  # the network at every step, MaskedCategorical's methods
                dist = self.actor_network.get_dist(td.select(*self.actor_network.in_keys, strict=False)[valid])
                return dist.log_prob(action), dist.entropy()

            monkeypatch.setattr(ReinforceLoss, "_log_prob_entropy", plain)
        actor.zero_grad()
        out = ReinforceLoss(actor, gamma=0.9, baseline="batch_mean", entropy_coeff=entropy_coeff,
                            episode_static=True)(ro)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        res.append((out, [p.grad.clone() for p in actor.parameters()]))
    (a, ga), (b, gb) = res
    assert set(a.keys()) == set(b.keys())
    for key in a.keys():
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
    assert a["entropy"] > 0


def test_logits_kept_from_collection_give_the_recomputed_loss_and_gradients_exactly(tiny_world, vectors):
    """train() runs the network once per update: the wave's logits (with gradients) serve the loss."""
    from keys_rl.nn import EpisodeParamsCache, make_actor
    from keys_rl.objectives import ReinforceLoss
    from keys_rl.rollout import EPISODE_STATIC_KEYS, rollout_episodes

    env = SemanticMapEnv(batch_size=8, seed=5, world=tiny_world)
    actor = make_actor(GCNPolicyNet(vectors))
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
    from keys_rl.nn import EpisodeParamsCache, make_actor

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
    from tensordict import TensorDict

    from keys_rl.nn import EpisodeParamsCache, make_actor

    class Fixed(torch.nn.Module):
        def forward(self, x):
            return logits.clone()

    R = logits.shape[0]
    step = lambda mask, t: TensorDict({"x": torch.zeros(R), K.ACTION_MASK: mask,  # noqa: E731
                                       K.STEP_COUNT: torch.full((R, 1), t)}, [R])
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
    from keys_rl.masks import masked_exp
    from keys_rl.nn.gcn import inverse_cdf_sample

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


@pytest.mark.parametrize("privileged", [False, True])
def test_partial_step_gives_the_playing_rows_a_full_step_and_freezes_the_others(tiny_world, privileged):
    """SemanticMapEnv steps only the rows in TorchRL's "_step" when at most half of a large batch plays."""
    from keys_rl.baselines import uniform_choice

    B = 300  # partial steps start at 256 rows
    envs = [SemanticMapEnv(batch_size=B, seed=7, world=tiny_world, privileged=privileged, start_pose="random",
                           track_path=True) for _ in range(2)]
    tds = [e.reset() for e in envs]
    assert torch.equal(tds[0][K.ACTION_MASK], tds[1][K.ACTION_MASK])
    action = uniform_choice(tds[0][K.ACTION_MASK], torch.Generator().manual_seed(0))
    played = torch.zeros(B, dtype=torch.bool)
    played[torch.randperm(B, generator=torch.Generator().manual_seed(1))[:100]] = True
    before = envs[1]._state.clone()
    full = envs[0].step(tds[0].set(K.ACTION, action))["next"]
    part = envs[1].step(tds[1].set(K.ACTION, torch.where(played, action, 0)).set("_step", played))["next"]
    same = lambda a, b: torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)  # noqa: E731  (NaN: not a pose)
    assert set(part.keys(True, True)) == set(full.keys(True, True))
    for key in full.keys(True, True):
        same(part.get(key)[played], full.get(key)[played])
    after = envs[1]._state
    assert set(after.keys()) == set(before.keys())
    for key in before.keys():
        same(after.get(key)[~played], before.get(key)[~played])  # frozen
        same(after.get(key)[played], envs[0]._state.get(key)[played])
    assert bool(part.get(K.REWARD)[~played].eq(0).all())


def test_run_episodes_sub_batch_gives_the_same_episodes(tiny_world, monkeypatch):
    """Only the rows still playing act and step: a deterministic policy plays the very same episodes."""
    from tensordict.nn import TensorDictModule

    from keys_rl.evaluation import run_episodes

    calls, real = [], SemanticMapEnv._partial_step
    monkeypatch.setattr(SemanticMapEnv, "_partial_step", lambda self, *a: calls.append(1) or real(self, *a))

    greedy = TensorDictModule(lambda m, p: torch.where(m, p, -1.0).argmax(-1),  # the first best pose: no ties drawn
                              in_keys=[K.ACTION_MASK, K.ORACLE_PROB], out_keys=[K.ACTION])
    res = []
    for sub in (True, False):
        env = SemanticMapEnv(batch_size=400, seed=3, world=tiny_world, start_pose="random", track_path=True,
                             privileged=[K.ORACLE_PROB])
        res.append(run_episodes(env, greedy, 800, progress=False, sub_batch=sub))
    assert res[0]["steps"].min() < res[0]["steps"].max()  # episodes end at different steps
    assert calls  # the partial steps ran
    for key in res[1]:
        assert torch.equal(res[0][key], res[1][key]), key


@pytest.fixture
def accelerator_paths(monkeypatch):
    """CPU tensors take the accelerators' sync-free paths (keys_rl.masks.host_reads_are_cheap is False)."""
    import keys_rl.masks

    monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", False)


def test_the_samplers_accelerator_path_draws_what_its_cpu_path_draws(monkeypatch):
    """Off the CPU the fast sampler checks row by row over every column, never narrowing or reading a flag on the
    host: the same actions and log-probabilities, fallback rows (mask outside the support, underflow) included."""
    import keys_rl.masks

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


def finds_two_thirds(env, seed=0):
    """A policy that goes straight to the target in two rows of three (so most episodes end at once), else at random."""
    from keys_rl.baselines import uniform_choice

    gen = torch.Generator().manual_seed(seed)

    def policy(td):
        mask = td[K.ACTION_MASK]
        found = env._state["found"] & mask
        use = found.any(-1) & (torch.arange(mask.shape[0]) % 3 != 0)
        return td.set(K.ACTION, torch.where(use, found.int().argmax(-1), uniform_choice(mask, gen)))

    return policy


def test_the_envs_accelerator_path_steps_every_row_and_gives_the_same_rollout(tiny_world, monkeypatch):
    """Off the CPU the env never counts the rows of a partial step (a host read): it steps every row, with the
    same observations; and an action outside the mask fails on the device (torch._assert_async)."""
    import keys_rl.masks
    from keys_rl.rollout import rollout_episodes

    calls, real = [], SemanticMapEnv._partial_step
    monkeypatch.setattr(SemanticMapEnv, "_partial_step", lambda self, *a: calls.append(1) or real(self, *a))
    outs = {}
    for cheap in (True, False):
        monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", cheap)
        calls.clear()
        env = SemanticMapEnv(batch_size=300, seed=2, world=tiny_world)  # partial steps from 256 rows
        outs[cheap] = (rollout_episodes(env, env.budget, finds_two_thirds(env)), len(calls))
    (cpu, partial), (accelerator, none) = outs[True], outs[False]
    assert partial > 0 and none == 0
    assert set(cpu.keys(True, True)) == set(accelerator.keys(True, True))
    for key in cpu.keys(True, True):
        assert torch.equal(cpu.get(key), accelerator.get(key)), key
    env = SemanticMapEnv(batch_size=2, seed=2, world=tiny_world)
    td = env.reset()
    bad = (~td[K.ACTION_MASK]).int().argmax(-1)  # a landmark node in each row
    with pytest.raises(RuntimeError):
        env.step(td.set(K.ACTION, bad))


@pytest.mark.parametrize("agents", [1, 2])
def test_training_on_the_accelerator_paths_gives_the_cpu_paths_weights_bit_for_bit(tmp_path, monkeypatch, agents):
    """What device=cuda runs differently (every sync-free branch), run on CPU: the very same trained weights."""
    import keys_rl.masks
    from test_train import tiny_cfg

    from keys_rl.train import train

    fast = ["train.episodes=256", "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false", "log.logger=none",
            f"agents={agents}"]
    ckpts = []
    for cheap in (True, False):
        monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", cheap)
        m = train(tiny_cfg(tmp_path / f"cheap{cheap}", *fast))
        ckpts += [[torch.load(a["checkpoint"], weights_only=True)["state_dict"] for a in m.get("agents", [m])]]
    for cpu, accelerator in zip(*ckpts):
        assert cpu.keys() == accelerator.keys() and all(torch.equal(cpu[k], accelerator[k]) for k in cpu)


#: Tensor methods that read values on the host (a wait for the device on an accelerator); .numpy() is not one of
#: them: it refuses device tensors
_HOST_READS = ("__bool__", "__int__", "__float__", "__index__", "item", "tolist", "cpu", "nonzero", "unique")


def _reads_a_mask(index) -> bool:
    """Whether an index holds a bool tensor (indexing by a mask counts its True entries on the host)."""
    parts = index if isinstance(index, tuple) else (index,)
    return any(isinstance(p, torch.Tensor) and p.dtype == torch.bool for p in parts)


@pytest.fixture
def host_reads(monkeypatch):
    """Counts host reads of tensor values (the list's entries name them) while ``reads.on`` is True."""
    class Reads(list):
        on = False

    reads = Reads()

    def counting(name, real, when=lambda *a: True):
        def method(*args, **kwargs):
            if reads.on and when(*args):
                reads.append(name)
            return real(*args, **kwargs)
        return method

    for name in _HOST_READS:
        monkeypatch.setattr(torch.Tensor, name, counting(name, getattr(torch.Tensor, name)))
    for name in ("__getitem__", "__setitem__"):
        monkeypatch.setattr(torch.Tensor, name, counting(name, getattr(torch.Tensor, name),
                                                         lambda t, index, *v: _reads_a_mask(index)))
    for name in ("nonzero", "equal", "unique", "masked_select"):
        monkeypatch.setattr(torch, name, counting(f"torch.{name}", getattr(torch, name)))
    return reads


@pytest.mark.parametrize("agents", [1, 2])
def test_off_the_cpu_a_training_rollouts_steps_read_nothing_on_the_host(tiny_world, vectors, monkeypatch, host_reads,
                                                                        agents):
    """The collection loop of train(cfg) on the accelerator paths: apart from the reset (rejection sampling), the
    network's pass at the wave's first step and the final restacking (one read: the wave's length), no step reads
    a tensor's value on the host, so the device is never waited for. On the CPU paths the same loop reads (cheaply)."""
    import keys_rl.masks
    from keys_rl.envs import AgentStackEnv
    from keys_rl.nn import StackedPolicyNet
    from keys_rl.nn import EpisodeParamsCache, WaveUniforms, make_actor
    from keys_rl.rollout import _Steps, rollout_episodes

    def paused(real):
        def method(*args, **kwargs):
            was, host_reads.on = host_reads.on, False
            try:
                return real(*args, **kwargs)
            finally:
                host_reads.on = was
        return method

    for owner, name in ((SemanticMapEnv, "reset"), (GCNPolicyNet, "forward"), (_Steps, "rollout")):
        monkeypatch.setattr(owner, name, paused(getattr(owner, name)))
    counts = {}
    for cheap in (True, False):
        monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", cheap)
        members = [SemanticMapEnv(batch_size=16, seed=k, world=tiny_world) for k in range(agents)]
        env = members[0] if agents == 1 else AgentStackEnv(members)
        torch.manual_seed(0)
        nets = [GCNPolicyNet(vectors) for _ in range(agents)]
        uniforms = WaveUniforms(env.budget, None if agents == 1 else [torch.Generator().manual_seed(k)
                                                                      for k in range(agents)], 16)
        net = nets[0] if agents == 1 else StackedPolicyNet(nets, 16)
        cache = EpisodeParamsCache(make_actor(net, uniform=uniforms), keep_graph=True, waves=True)
        uniforms.new_wave()
        host_reads.clear()
        host_reads.on = True
        with torch.no_grad():
            rollout = rollout_episodes(env, env.budget, cache)
        host_reads.on = False
        counts[cheap] = (list(host_reads), rollout.shape[1])
    (cpu_reads, steps), (device_reads, same_steps) = counts[True], counts[False]
    assert steps == same_steps and len(cpu_reads) >= steps  # the CPU paths: at least one read per step
    assert device_reads == []


def test_a_waves_numbers_and_the_generator_after_it_do_not_depend_on_how_long_the_wave_lasted():
    """WaveUniforms draws steps x rows at a wave's first call: a wave of 2 steps and one of 5 leave the generator in
    the same state; outside a wave, and past its steps, it draws per call (the default sampler's numbers)."""
    from keys_rl.nn import WaveUniforms

    def waves(lengths, generators=None):
        u, out = WaveUniforms(6, generators, None if generators is None else 2), []
        for n in lengths:
            u.new_wave()
            out.append(torch.stack([u(4 if generators else 3, torch.float32, "cpu") for _ in range(n)]))
        return out

    torch.manual_seed(0)
    short = waves([2, 6])
    torch.manual_seed(0)
    long = waves([5, 6])
    assert torch.equal(short[0], long[0][:2]) and torch.equal(short[1], long[1])
    gens = lambda: [torch.Generator().manual_seed(s) for s in (1, 2)]  # noqa: E731
    a, b = waves([1, 3], gens()), waves([6, 3], gens())
    assert torch.equal(a[1], b[1])
    torch.manual_seed(0)
    u = WaveUniforms(2)
    per_call = torch.stack([u(3, torch.float32, "cpu") for _ in range(2)])  # no wave started
    u.new_wave()
    in_wave = torch.stack([u(3, torch.float32, "cpu") for _ in range(3)])  # the third call is past the wave
    torch.manual_seed(0)
    assert torch.equal(per_call, torch.rand(2, 3, 1))
    assert torch.equal(in_wave[:2], torch.rand(2, 3, 1)) and torch.equal(in_wave[2], torch.rand(3, 1))


def test_the_cache_in_waves_mode_refuses_a_new_episode_it_was_not_told_about(tiny_world, vectors):
    from keys_rl.nn import EpisodeParamsCache, make_actor

    env = SemanticMapEnv(batch_size=4, seed=0, world=tiny_world)
    cache = EpisodeParamsCache(make_actor(GCNPolicyNet(vectors)), waves=True)
    with torch.no_grad():
        td = cache(env.reset())
        cache(env.step(td)["next"])  # continues the wave
        cache.reset_cache()
        cache(env.reset())  # a new wave, announced
        with pytest.raises(RuntimeError, match="reset_cache"):
            cache(env.reset())  # a new wave, not announced
