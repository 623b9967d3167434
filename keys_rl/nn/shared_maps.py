"""Which rows of a padded map batch hold the very same map (so their GCN embeddings can be computed once).

A fixed training layout repeats one map in every row; evaluation episodes repeat the
held-out layouts. :func:`layout_groups` finds those groups exactly (entry by entry), and
:class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` propagates each group's map once.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["layout_groups"]

_HASH_WEIGHTS: dict = {}


def _hash_weights(length: int, device) -> Tensor:
    key = (length, str(device))
    if key not in _HASH_WEIGHTS:  # a fixed private generator: the global RNG is never touched
        gen = torch.Generator().manual_seed(0x6B657973)
        _HASH_WEIGHTS[key] = torch.rand(length, generator=gen, dtype=torch.float64).to(device)
    return _HASH_WEIGHTS[key]


def layout_groups(node_class: Tensor, edge_index: Tensor, edge_mask: Tensor) -> tuple[Tensor, Tensor] | None:
    r"""Groups the rows of a padded map batch that hold the very same map.

    Two rows are the same map when their ``node_class``, ``edge_index`` and ``edge_mask``
    are equal entry by entry. The common case (every row equal to row 0: a fixed training
    layout) costs one comparison pass; otherwise rows are bucketed by a random linear hash
    and every row is then compared with its bucket's first row, so a hash collision can
    never merge different maps (the function then returns ``None``).

    Args:
        node_class: ``[B, N]``; edge_index: ``[B, 2, E]``; edge_mask: ``[B, E]``.

    Returns:
        ``(first, inverse)``: ``first [U]`` one row index per distinct map (the first row
        holding it; maps in no particular order) and ``inverse [B]`` the position in ``first``
        of every row's map, so ``node_class[first][inverse] == node_class``; ``None`` when
        every row is its own map (nothing to share) or hashing could not separate them.

    Example:
        >>> import torch
        >>> nc = torch.tensor([[0, 3], [0, 4], [0, 3]])
        >>> ei, em = torch.zeros(3, 2, 1, dtype=torch.long), torch.zeros(3, 1, dtype=torch.bool)
        >>> first, inverse = layout_groups(nc, ei, em)
        >>> torch.equal(nc[first][inverse], nc)
        True
    """
    B = node_class.shape[0]
    if B < 2:
        return None
    parts = (node_class.reshape(B, -1), edge_index.reshape(B, -1), edge_mask.reshape(B, -1))
    # every row equal to row 0: one fused comparison per tensor (free for the broadcast views of a fixed layout)
    if all(torch.equal(t, t[:1].expand_as(t)) for t in parts):
        return torch.zeros(1, dtype=torch.long, device=node_class.device), torch.zeros(
            B, dtype=torch.long, device=node_class.device)
    h = sum(t.to(torch.float64) @ _hash_weights(t.shape[1], t.device) for t in parts)
    _, inverse = torch.unique(h, return_inverse=True)
    U = int(inverse.max()) + 1
    if U == B:
        return None
    first = torch.full((U,), B, dtype=torch.long, device=h.device).scatter_reduce(
        0, inverse, torch.arange(B, device=h.device), "amin")
    rep = first[inverse]
    if not all(torch.equal(t, t[rep]) for t in parts):
        return None  # a hash collision: do not share anything
    return first, inverse
