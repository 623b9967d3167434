"""Boolean-mask arithmetic that stays fast on CPU, and a uniform draw among a mask's entries.

On the CPU builds of torch used here, kernels that read or write ``bool`` tensors
element-wise — ``any``, ``where``, ``masked_fill``, ``bool -> float`` — are much slower
than the same work on ``uint8`` (``docs/performance.md``). A ``bool`` tensor can be
reinterpreted as ``uint8`` without a copy, so the hot paths (the env's masks, the sampler,
the loss) go through these helpers; the values are exactly those of the plain ``bool``
expressions.

Example:
    >>> import torch
    >>> mask = torch.tensor([[True, False, True], [False, False, False]])
    >>> rows_any(mask).tolist(), bool(any_true(mask))
    ([True, False], True)
    >>> rows_any(outside(mask, torch.tensor([[True, False, False], [True, True, True]]))).tolist()
    [True, False]
    >>> support_width(torch.tensor([[True, False, False, False], [False, True, False, False]]))
    2
    >>> w, top = masked_exp(torch.tensor([[1.0, 9.0, 3.0], [0.0, 0.0, 0.0]]), mask)
    >>> w[0].tolist(), top.squeeze(-1).tolist()
    ([0.1353352814912796, 0.0, 1.0], [3.0, 0.0])
    >>> bool(mask[0, uniform_choice(mask[:1], torch.Generator().manual_seed(0))[0]])
    True
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["CPU_HOST_READS", "UNDERFLOW", "host_reads_are_cheap", "any_true", "rows_any", "outside", "support_width",
           "repeats_one_row", "row_counts", "as_float", "masked_sums", "masked_max", "masked_exp", "uniform_choice"]

_CHUNK_BYTES = 4 * 1024 * 1024  # masked_sums: the largest float copy of a mask block (cache-sized, heap-served)
_FAR = 1e30  # pushes masked-out logits below every allowed one (finite: no inf - inf)
#: a sum of :func:`masked_exp` weights below this has lost its precision: recompute it exactly
UNDERFLOW = 1e-30


#: False: CPU tensors take the accelerators' sync-free paths too (see :func:`host_reads_are_cheap`; for tests)
CPU_HOST_READS = True


def host_reads_are_cheap(t: Tensor) -> bool:
    """Whether reading ``t``'s values on the host (``bool(...)``, ``int(...)``) costs no wait for a device: on CPU.

    The CPU paths use such reads where they save work (one batch-wide check instead of a
    row-wise fallback, the count of rows a partial step plays, the sampler's support
    width); on an accelerator each would wait for the device, so it takes a sync-free
    equivalent with the same results. This is the one place that chooses;
    :data:`CPU_HOST_READS` ``= False`` runs the accelerator paths on CPU tensors
    (``tests/test_masks.py`` checks that both give the same numbers).
    """
    return CPU_HOST_READS and t.device.type == "cpu"


def any_true(mask: Tensor) -> Tensor:
    """``mask.any()`` (a 0-d bool tensor)."""
    return mask.view(torch.uint8).max() > 0 if mask.numel() else torch.zeros((), dtype=torch.bool, device=mask.device)


def rows_any(mask: Tensor) -> Tensor:
    """``mask.any(-1)``."""
    return mask.view(torch.uint8).amax(-1) > 0


def outside(mask: Tensor, support: Tensor) -> Tensor:
    """``mask & ~support`` (broadcasting): the entries of ``mask`` that ``support`` does not hold."""
    return mask.view(torch.uint8) > support.view(torch.uint8)


def support_width(mask: Tensor) -> int:
    """One past the last column that some row of ``mask [R, N]`` allows (``N`` for an empty mask); a host sync.

    Columns from there on are False in every row, so per-row work (a cumulative sum, a
    draw) can stop there: pose nodes come first in every map (``keys_rl.keys``).
    """
    used = mask.view(torch.uint8).amax(0).nonzero()
    return int(used[-1]) + 1 if used.numel() else mask.shape[-1]


def repeats_one_row(t: Tensor) -> bool:
    """Whether ``t [n, ...]`` (``n > 1``) is a broadcast view of one row (stride 0 along its first dim), as a fixed
    layout's map entries are handed out: every row is the same, so work on one row holds for all.

    Example:
        >>> repeats_one_row(torch.zeros(1, 3).expand(4, 3)), repeats_one_row(torch.zeros(4, 3))
        (True, False)
    """
    return t.ndim > 0 and t.shape[0] > 1 and t.stride(0) == 0


def row_counts(mask: Tensor) -> Tensor:
    """``[n, 1]`` int64: the ``True`` entries of each row of ``mask [n, N]``, summed as uint8; counted once for a
    broadcast view of one row (stride 0, as a fixed layout's pose mask: every row is the same).

    Example:
        >>> row_counts(torch.tensor([[True, False, True]]).expand(4, 3)).squeeze(-1).tolist()
        [2, 2, 2, 2]
    """
    one = repeats_one_row(mask)
    counts = (mask[:1] if one else mask).view(torch.uint8).sum(-1, keepdim=True, dtype=torch.int32).long()
    return counts.expand(mask.shape[0], 1).contiguous() if one else counts


def as_float(mask: Tensor, dtype: torch.dtype = torch.float32) -> Tensor:
    """``mask.to(dtype)`` (0. / 1.)."""
    return mask.view(torch.uint8).to(dtype)


def masked_sums(mask: Tensor, values: Tensor) -> Tensor:
    """``torch.bmm(as_float(mask), values)``: ``[B, T, N]`` masks times ``[B, N, C]`` values, ``[B, T, C]``.

    Computed in blocks of rows whose float copy of the mask stays within 4 MiB: a whole
    ``[640, 10, 1500]`` float mask (a stack of 10 agents) is 38 MB, above glibc's mmap
    threshold (:data:`keys_rl.compute.process.MMAP_THRESHOLD`), so it was a fresh, page-faulted
    mapping at every update. Differentiable in ``values``.
    """
    B, T, N = mask.shape
    rows = max(1, _CHUNK_BYTES // max(T * N * values.element_size(), 1))
    if rows >= B:
        return torch.bmm(as_float(mask, values.dtype), values)
    # split, not sliced: the backward of a split is one cat (slices would each add into a zero-filled full gradient)
    return torch.cat([torch.bmm(as_float(m, values.dtype), v) for m, v in zip(mask.split(rows), values.split(rows))])


def masked_max(x: Tensor, mask: Tensor) -> Tensor:
    """``torch.where(mask, x, -inf).amax(-1, keepdim=True)`` for ``x`` without ``+inf`` (``-inf`` for empty rows).

    Not differentiable (the result is detached).
    """
    # x - FAR * (1 - mask) in one pass (the allowed entries are x itself, so the max is theirs exactly)
    top = torch.sub(x.detach(), 1 - mask.view(torch.uint8), alpha=_FAR).amax(-1, keepdim=True)
    return torch.where(top > -_FAR / 2, top, float("-inf"))


def masked_exp(logits: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """``(weights, top)``: ``exp(logits - top)`` on ``mask`` and 0 elsewhere, ``top`` the row max over ``mask``.

    ``weights / weights.sum(-1)`` is the softmax of the masked logits (``MaskedCategorical``'s
    probabilities) up to float rounding. ``top`` is ``[..., 1]``, detached, and 0 for rows
    with an empty mask (their weights are all 0). Allowed entries far below ``top`` (about
    87 in float32) underflow to 0: callers that renormalise on a smaller mask must check
    the total against :data:`UNDERFLOW`.
    """
    top = masked_max(logits, mask)
    top = torch.where(torch.isfinite(top), top, 0.0)
    if logits.requires_grad and torch.is_grad_enabled():
        return _MaskedExp.apply(logits, mask, top), top
    return _masked_exp(logits, mask, top), top


def _masked_exp(logits: Tensor, mask: Tensor, top: Tensor) -> Tensor:
    return (logits - top).clamp_max(0.0).exp() * mask.view(torch.uint8)


class _MaskedExp(torch.autograd.Function):
    r""":func:`masked_exp`'s weights ``w`` with the backward pass ``grad * w`` in one product.

    On the mask :math:`\partial w / \partial x = w` (``logits - top <= 0`` there, so the clamp passes the
    gradient), and 0 off it: the same values as autograd's chain of four products and a select, on the
    mask bit for bit (off it a zero whose sign may differ, which the callers' masks discard).
    """

    generate_vmap_rule = True

    @staticmethod
    def forward(logits: Tensor, mask: Tensor, top: Tensor) -> Tensor:
        return _masked_exp(logits, mask, top)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        ctx.save_for_backward(output)

    @staticmethod
    def backward(ctx, grad: Tensor):
        (weights,) = ctx.saved_tensors
        return grad * weights, None, None


def uniform_choice(cand: torch.Tensor, generator: torch.Generator | None = None) -> torch.Tensor:
    """Index of a uniformly chosen ``True`` entry of every row of ``cand [*B, N]`` (rows must have one).

    One uniform number per row picks the rank ``k`` among the row's candidates, and a
    search in their running count finds the ``k``-th: the law of the argmax of i.i.d.
    uniform keys over the candidates, without drawing ``N`` numbers per row.

    Example:
        >>> c = torch.tensor([[False, True, False, True], [True, False, False, False]])
        >>> a = uniform_choice(c, torch.Generator().manual_seed(0))
        >>> bool(c.gather(1, a[:, None]).all())
        True
    """
    flat = cand.reshape(-1, cand.shape[-1])
    count = flat.cumsum(-1, dtype=torch.int32)
    total = count[:, -1:]
    u = torch.rand(total.shape, generator=generator, device=cand.device, dtype=torch.float64)
    k = torch.minimum((u * total).to(torch.int32), total - 1)  # rank of the chosen candidate, 0-based
    return torch.searchsorted(count, k, right=True).squeeze(-1).reshape(cand.shape[:-1])
