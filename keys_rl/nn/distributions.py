r"""Sampling from the policy's masked categorical distribution, and its probabilities.

:class:`InverseCDFMaskedCategorical` is TorchRL's ``MaskedCategorical`` with another
sampler (inverse-CDF lookup of one uniform number per row, the same law);
:func:`masked_probs` gives the distribution's probabilities and log-probabilities from
fused kernels; :func:`masked_categorical_keys` tells whether an actor samples such a
distribution, and from which keys.

Example:
    >>> import torch
    >>> logits, mask = torch.tensor([[0.0, 1.0, 2.0]]), torch.tensor([[True, False, True]])
    >>> probs, log_probs = masked_probs(logits, mask)
    >>> torch.allclose(probs, InverseCDFMaskedCategorical(logits=logits, mask=mask).probs)
    True
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch import Tensor
from torchrl.modules import MaskedCategorical

__all__ = ["InverseCDFMaskedCategorical", "inverse_cdf_sample", "masked_categorical_keys", "masked_probs"]


class InverseCDFMaskedCategorical(MaskedCategorical):
    r"""``MaskedCategorical`` that draws a sample by inverse-CDF lookup: one uniform number per row.

    Instead of ``torch.multinomial`` (what ``Categorical.sample`` uses): a cumulative sum,
    one uniform :math:`u \sim U[0, 1)` per row and a binary search for the first :math:`i`
    with :math:`\mathrm{cdf}_i > u \cdot \mathrm{cdf}_N`, which draws from the same
    distribution (up to float rounding of the cumulative sum). Masked outcomes
    (probability 0) are never drawn: a zero-width interval cannot contain :math:`u`, and a
    draw that rounding pushes past the end is moved back to the row's last allowed
    outcome. Other sample shapes, sparse masks, ``log_prob``, ``entropy`` and ``mode`` are
    ``MaskedCategorical``'s.

    ``uniform`` (optional, a callable ``(rows, dtype, device) -> [rows, 1]``) replaces the
    global-RNG ``torch.rand``: training draws a wave's numbers at once with
    :class:`~keys_rl.nn.wave_uniforms.WaveUniforms` (with one generator per agent in a stack).

    Example:
        >>> import torch
        >>> d = InverseCDFMaskedCategorical(logits=torch.zeros(3, 4), mask=torch.tensor([[1, 0, 0, 1]] * 3).bool())
        >>> bool(torch.isin(d.sample(), torch.tensor([0, 3])).all())
        True
    """

    def __init__(self, *args, uniform: Callable[[int, torch.dtype, torch.device], Tensor] | None = None, **kwargs):
        super().__init__(*args, **kwargs)
        self._uniform = uniform

    def sample(self, sample_shape: torch.Size | Sequence[int] | None = None) -> Tensor:
        if (sample_shape is not None and torch.Size(sample_shape).numel() != 1) or self._sparse_mask:
            return super().sample(sample_shape)
        shape = torch.Size(sample_shape or ()) + self._batch_shape
        probs = self.probs.detach()
        return inverse_cdf_sample(probs.reshape(-1, probs.shape[-1]), self._uniform).reshape(shape)


def inverse_cdf_sample(probs: Tensor, uniform: Callable | None = None) -> Tensor:
    """One draw per row of ``probs [R, N]`` (rows need not be normalised) by inverse-CDF lookup.

    ``uniform(R, dtype, device)`` supplies the ``[R, 1]`` uniform numbers (default: the
    global RNG's ``torch.rand``). See :class:`InverseCDFMaskedCategorical`.
    """
    return _draw_from_cdf(probs.cumsum(-1), uniform)


def _draw_from_cdf(cdf: Tensor, uniform: Callable | None = None) -> Tensor:
    """:func:`inverse_cdf_sample` from the rows' cumulative sums ``cdf [R, N]``."""
    if uniform is None:
        u = torch.rand(cdf.shape[0], 1, dtype=cdf.dtype, device=cdf.device)
    else:
        u = uniform(cdf.shape[0], cdf.dtype, cdf.device)
    total = cdf[:, -1:]
    # below the total, so the search ends in a positive-width interval (past the last allowed outcome the
    # cdf equals the total): a product that rounds up to the total becomes the last allowed outcome
    v = torch.minimum(u * total, torch.nextafter(total, torch.zeros_like(total)))
    return torch.searchsorted(cdf, v, right=True).squeeze(-1)


def masked_categorical_keys(actor, cls: type = MaskedCategorical) -> tuple | None:
    """``(logits_key, mask_key)`` if ``actor`` ends in a ``cls`` (sub)class sampler of exactly those keys, else None.

    Example:
        >>> from tensordict.nn import TensorDictModule
        >>> from torchrl.modules import ProbabilisticActor
        >>> actor = ProbabilisticActor(TensorDictModule(torch.nn.Identity(), ["x"], ["scores"]),
        ...                            in_keys={"logits": "scores", "mask": "allowed"}, out_keys=["action"],
        ...                            distribution_class=MaskedCategorical)
        >>> masked_categorical_keys(actor), masked_categorical_keys(actor, InverseCDFMaskedCategorical)
        (('scores', 'allowed'), None)
    """
    try:
        mod = actor[-1]
    except (TypeError, IndexError, KeyError):
        return None
    dist_cls = getattr(mod, "distribution_class", None)
    if not (isinstance(dist_cls, type) and issubclass(dist_cls, cls)):
        return None
    keys = dict(zip(getattr(mod, "dist_keys", ()), getattr(mod, "in_keys", ())))
    return (keys["logits"], keys["mask"]) if set(keys) == {"logits", "mask"} else None


def masked_probs(logits: Tensor, mask: Tensor, log: bool = True) -> tuple[Tensor, Tensor | None]:
    """``(probs, log_probs)`` of ``MaskedCategorical(logits, mask=mask)`` (0 and ``-inf`` outside ``mask``).

    The distribution's own values up to float rounding, from the fused ``softmax`` /
    ``log_softmax`` kernels (instead of the distribution's ``logsumexp`` normalisation and
    ``exp`` of ``-inf`` entries). ``log=False`` skips the log-probabilities (``None``).
    """
    masked = logits.masked_fill(~mask, float("-inf"))
    return torch.softmax(masked, -1), (torch.log_softmax(masked, -1) if log else None)
