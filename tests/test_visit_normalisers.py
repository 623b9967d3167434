"""The visit normalisers (compute=fastest): each step's softmax normaliser as the first step's less the visited nodes' weights. Equal
to the mask products up to float rounding (values and gradients), checked against the masks row by row (a row whose
masks are otherwise, or whose normaliser cancels, takes the products), and a row's values never depend on the others."""

import pytest
import torch
from test_train import compose_cfg

from keys_rl import SemanticMapEnv
from keys_rl.errors import ConfigError
from keys_rl.objectives import ReinforceLoss
from keys_rl.objectives.log_prob import _not_less_visited, episode_log_prob_entropy, visit_log_prob_entropy
from keys_rl.objectives.returns import valid_steps
from keys_rl.envs.rollout import rollout_episodes

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def random_rollout(rows=48, seed=0, **env_kw):
    """``(mask, action, valid)`` of a rollout of random allowed actions on the paper's env 0."""
    torch.manual_seed(seed)
    env = SemanticMapEnv(batch_size=rows, seed=seed, **env_kw)
    td = rollout_episodes(env, env.budget)
    return td["action_mask"], td["action"], valid_steps(td["next", "done"])


def both(logits, mask, action, valid):
    """Values and logit gradients of the visits path and of the mask products."""
    out = []
    for f in (visit_log_prob_entropy, episode_log_prob_entropy):
        x = logits.clone().requires_grad_()
        lp, h = f(x, mask, action, valid, entropy_grad=True)
        out.append((lp.detach(), h.detach(), torch.autograd.grad(lp.sum() + 0.3 * h.sum(), x)[0]))
    return out


@pytest.mark.parametrize("scale", [1.0, 8.0])
def test_visit_normalisers_give_the_mask_products_values_and_gradients(scale):
    mask, action, valid = random_rollout()
    assert valid.sum(1).max() > 3  # episodes of several steps
    logits = torch.randn(mask.shape[0], mask.shape[-1]) * scale
    assert not _not_less_visited(mask, mask[:, 0], action, valid).any()  # the env's masks: the first less the visits
    (lp, h, g), (lp0, h0, g0) = both(logits, mask, action, valid)
    torch.testing.assert_close(lp, lp0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(h, h0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(g, g0, rtol=1e-4, atol=1e-5)


def test_a_sharp_policys_gradients_keep_their_small_terms():
    """A trained policy visits its top nodes in turn, so Z_t falls fast and the gradient terms ~1 / Z_t of the last
    steps are huge: the nodes' derivatives must not come from differences of those (autograd through the
    subtraction lost the first step's terms to float32 rounding and trained another policy)."""
    mask, action, valid = random_rollout(rows=32, seed=4)
    logits = torch.zeros(mask.shape[0], mask.shape[-1])
    for t in range(mask.shape[1]):  # each episode's action at step t is its best node left: weight e^(-6t)
        steps = valid[:, t]
        logits[steps.nonzero().squeeze(-1), action[steps, t]] = 20.0 - 6.0 * t
    assert valid.sum(1).max() >= 4
    (lp, h, g), (lp0, h0, g0) = both(logits, mask, action, valid)
    # log-probabilities of logits near 20 are differences of numbers near 20: float32's rounding there is ~2e-6 per
    # operation, and the reference's log-sum-exp over 1,500 nodes takes several (the old bug was off by 1.25)
    torch.testing.assert_close(lp, lp0, rtol=1e-5, atol=1e-4)
    torch.testing.assert_close(g, g0, rtol=1e-4, atol=1e-4)


def test_rows_whose_masks_are_not_the_first_less_the_visits_take_the_products_and_alone():
    mask, action, valid = random_rollout(rows=16, seed=1)
    mask = mask.clone()
    node = mask[2, 1].nonzero()[-1, 0]
    if node == action[2, 1]:
        node = mask[2, 1].nonzero()[-2, 0]
    mask[2, 1:, node] = False  # row 2 loses one more node than it visited
    mask[5, 1, action[5, 0]] = True  # row 5 may visit its first node again
    bad = _not_less_visited(mask, mask[:, 0], action, valid)
    assert bad.nonzero().squeeze(-1).tolist() == [2, 5]
    logits = torch.randn(mask.shape[0], mask.shape[-1]) * 3
    (lp, h, g), (lp0, h0, g0) = both(logits, mask, action, valid)
    torch.testing.assert_close(lp, lp0, rtol=1e-5, atol=1e-5)  # with the visits formula row 2 would be off
    torch.testing.assert_close(h, h0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(g, g0, rtol=1e-4, atol=1e-5)
    # a row's values are those it gets alone, whatever the other rows (here: rows 2 and 5 take the products)
    for rows in (slice(0, 2), slice(6, 16)):
        sub = visit_log_prob_entropy(logits[rows], mask[rows], action[rows], valid[rows], entropy_grad=False)
        steps = torch.zeros_like(valid)
        steps[rows] = valid[rows]
        full = visit_log_prob_entropy(logits, mask, action, valid, entropy_grad=False)
        assert torch.equal(sub[0], full[0][steps[valid]]) and torch.equal(sub[1], full[1][steps[valid]])


def test_a_normaliser_that_would_cancel_takes_the_products():
    """After the one node that holds nearly all the weight is visited, Z_1 / Z_0 < 1e-9: that row takes the products
    (exact to float32 there), the others keep the subtraction."""
    mask, action, valid = random_rollout(rows=8, seed=2)
    logits = torch.zeros(mask.shape[0], mask.shape[-1])
    logits[0, action[0, 0]] = 30.0  # e^-30 ~ 1e-13 of the weight is left after the first step
    assert valid[0, 1]
    (lp, h, _), (lp0, h0, _) = both(logits, mask, action, valid)
    torch.testing.assert_close(lp, lp0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(h, h0, rtol=1e-5, atol=1e-5)


def test_the_loss_option_and_its_error():
    from keys_rl.nn import build_actor
    from keys_rl.world import Ontology

    cfg = compose_cfg()
    actor = build_actor(cfg.model, cfg.vocab, Ontology.load("paper"))
    env = SemanticMapEnv(batch_size=16, seed=3)
    torch.manual_seed(3)
    with torch.no_grad():
        td = rollout_episodes(env, env.budget, actor)
    res = []
    for normalisers in ("masks", "visits"):
        loss = ReinforceLoss(actor, gamma=0.5, baseline="batch_mean", entropy_coeff=0.01, episode_static=True,
                             normalisers=normalisers)(td)
        total = loss["loss_objective"] + loss["loss_entropy"]
        res.append((total.detach(), torch.autograd.grad(total, list(actor.parameters()))))
    torch.testing.assert_close(res[0][0], res[1][0], rtol=1e-5, atol=1e-6)
    for a, b in zip(res[0][1], res[1][1]):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    with pytest.raises(ConfigError, match="normalisers"):
        ReinforceLoss(actor, episode_static=True, normalisers="visit")
    with pytest.raises(ConfigError, match="no per-episode normalisers"):  # it would change nothing there
        ReinforceLoss(actor, episode_static=False, normalisers="visits")


