"""keys_rl.world.spawn: the hidden model's probabilities over a map, its sampler, and the oracles' posteriors."""

from pathlib import Path

import pytest
import torch

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.world import Ontology, WorldConfig, environment, load_map
from keys_rl.world.spawn import (SpawnSampler, draw_until_any, landmark_probs, oracle_paper, oracle_prob,
                                 presence_probs)

APARTMENT = Path(__file__).resolve().parent.parent / "examples" / "apartment.json"


def test_the_oracles_posteriors_on_a_map_are_the_products_and_maxima_over_its_landmarks():
    """On the apartment with environment 2's P: each pose's 1 - prod(1 - p) and max p, computed pose by pose."""
    onto = Ontology.load("paper")
    m = load_map(APARTMENT, onto)
    P = environment(2, WorldConfig(), onto)[1][0]
    cid = onto.classes.index("keys")
    p_lm = P[cid, m.landmark_class_ids]
    lm, pose = m.visibility
    prob = oracle_prob(torch.log1p(-p_lm[lm]), pose, m.num_poses)
    paper = oracle_paper(p_lm[lm], pose, m.num_poses)
    assert prob.shape == paper.shape == (m.num_poses,)
    for i in range(m.num_poses):
        seen = p_lm[lm[pose == i]].tolist()
        assert prob[i].item() == pytest.approx(1 - torch.tensor([1 - p for p in seen]).prod().item(), abs=1e-6)
        assert paper[i].item() == pytest.approx(max(seen, default=0.0))
    assert (prob >= paper - 1e-6).all() and prob.max() > 0
    # a landmark known to be empty drops out of the product (its log(1 - p) is 0): the poses that see it drop
    best = int(prob.argmax())
    seen = lm[pose == best]
    gone = int(seen[p_lm[seen].argmax()])
    empty = lm == gone
    known = oracle_prob(torch.where(empty, 0.0, torch.log1p(-p_lm[lm])), pose, m.num_poses)
    sees = torch.zeros(m.num_poses, dtype=torch.bool).index_fill(0, pose[empty], True)
    assert known[best] < prob[best] and (known[sees] <= prob[sees]).all()
    assert torch.equal(known[~sees], prob[~sees])

def test_batched_posteriors_are_the_rows_posteriors():
    g = torch.Generator().manual_seed(0)
    p, pose = torch.rand(3, 7, generator=g) * 0.9, torch.randint(0, 4, (3, 7), generator=g)
    both = oracle_prob(torch.log1p(-p), pose, 5), oracle_paper(p, pose, 5)
    for b in range(3):
        assert torch.equal(both[0][b], oracle_prob(torch.log1p(-p[b]), pose[b], 5))
        assert torch.equal(both[1][b], oracle_paper(p[b], pose[b], 5))
    assert (both[0][:, 4] == 0).all() and (both[1][:, 4] == 0).all()  # node 4 is no edge's pose


def test_presence_is_one_minus_the_product_of_misses():
    p = torch.tensor([[0.5, 0.2, 0.0], [0.0, 0.0, 0.0]])
    assert presence_probs(p).tolist() == pytest.approx([1 - 0.5 * 0.8, 0.0])


def test_draw_until_any_is_bernoulli_conditioned_on_a_success():
    """Two coins of 1/2 given at least one head: each of the three outcomes has probability 1/3."""
    prob = torch.full((30000, 2), 0.5)
    out = draw_until_any(prob, torch.Generator().manual_seed(0))
    assert out.any(-1).all()
    freq = torch.bincount(out[:, 0].long() * 2 + out[:, 1].long(), minlength=4).float() / len(out)
    assert freq[0] == 0 and (freq[1:] - 1 / 3).abs().max() < 0.015
    sure = draw_until_any(torch.tensor([[0.0, 1.0, 0.0]]), torch.Generator().manual_seed(1))
    assert sure.tolist() == [[False, True, False]]


def test_landmark_probs_read_the_model_on_landmarks_only():
    onto = Ontology.load("paper")
    lay, models = environment([0, 1], WorldConfig(num_poses=30, landmarks_min=3, landmarks_max=6), onto)
    targets = onto.target_ids("seen")
    probs = landmark_probs(lay[K.NODE_CLASS], lay[K.POSE_MASK], models, targets)
    assert probs.shape == (2, len(targets), lay[K.NODE_CLASS].shape[-1])
    assert (probs.permute(0, 2, 1)[lay[K.POSE_MASK]] == 0).all()
    b, n = 1, int((~lay[K.POSE_MASK][1] & lay[K.NODE_MASK][1]).nonzero()[0, 0])
    assert torch.equal(probs[b, :, n], models[b, targets, lay[K.NODE_CLASS][b, n]])


def test_the_sampler_of_fixed_layouts_draws_present_targets_and_their_objects():
    onto = Ontology.load("paper")
    lay, models = environment([0, 1], WorldConfig(num_poses=30, landmarks_min=3, landmarks_max=6), onto)
    targets = onto.target_ids("seen")
    sampler = SpawnSampler(models, targets, "seen", lay)
    bank = torch.tensor([0, 1, 1, 0])
    choice, spawned, prob = sampler.draw(torch.Generator().manual_seed(0), bank, lay[bank])
    assert spawned.any(-1).all() and (prob[spawned] > 0).all() and not spawned[lay[K.POSE_MASK][bank]].any()
    full = landmark_probs(lay[K.NODE_CLASS], lay[K.POSE_MASK], models, targets)
    assert torch.equal(prob, full[bank, choice])
    again = sampler.draw(torch.Generator().manual_seed(0), bank, lay[bank])
    assert all(torch.equal(a, b) for a, b in zip((choice, spawned, prob), again))  # the generator's numbers only
    with pytest.raises(KeysRLError, match="cannot hold any seen target class"):
        SpawnSampler(torch.zeros_like(models), targets, "seen", lay)
