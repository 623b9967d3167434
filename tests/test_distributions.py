"""Tests of keys_rl.nn.distributions: the inverse-CDF sampler, masked_probs, masked_categorical_keys."""

import pytest
import torch
from torchrl.modules import MaskedCategorical

from keys_rl import keys as K
from keys_rl.nn import InverseCDFMaskedCategorical, make_actor, masked_categorical_keys, masked_probs

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def test_inverse_cdf_sampler_draws_from_the_masked_categorical():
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
    plain = MaskedCategorical(logits=small.logits, mask=mask.expand(50, -1))
    torch.testing.assert_close(small.log_prob(got), plain.log_prob(got))
    assert small.sample((3,)).shape == (3, 50)


def test_inverse_cdf_sampler_never_draws_a_trailing_masked_outcome(monkeypatch):
    mask = torch.tensor([[True, True, False, False], [False, True, True, False]])
    dist = InverseCDFMaskedCategorical(logits=torch.zeros(2, 4), mask=mask)
    ones = torch.ones
    monkeypatch.setattr(torch, "rand", lambda *shape, **kw: ones(*shape, **kw))  # u = 1: past the end
    assert dist.sample().tolist() == [1, 2]


def test_masked_probs_are_the_masked_categoricals_probabilities():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(5, 7, generator=g) * 3
    mask = torch.rand(5, 7, generator=g) < 0.5
    mask[:, 2] = True
    dist = MaskedCategorical(logits=logits, mask=mask)
    probs, log_probs = masked_probs(logits, mask)
    torch.testing.assert_close(probs, dist.probs)
    assert bool((probs[~mask] == 0).all()) and bool(torch.isneginf(log_probs[~mask]).all())
    every = torch.stack([dist.log_prob(torch.full((5,), j)) for j in range(7)], -1)  # [5, 7]
    torch.testing.assert_close(log_probs[mask], every[mask])
    assert masked_probs(logits, mask, log=False)[1] is None


def test_masked_categorical_keys_names_the_keys_of_a_masked_actor_only():
    actor = make_actor(torch.nn.Identity(), in_keys=["x"])
    assert masked_categorical_keys(actor) == (K.LOGITS, K.ACTION_MASK)
    assert masked_categorical_keys(actor, InverseCDFMaskedCategorical) == (K.LOGITS, K.ACTION_MASK)
    assert masked_categorical_keys(torch.nn.Linear(2, 2)) is None  # no sampling module
