"""Which rows of a padded map batch hold the very same map (so their GCN embeddings can be computed once).

A fixed training layout repeats one map in every row; evaluation episodes repeat the
held-out layouts. :func:`layout_groups` finds those groups exactly (entry by entry), and
:class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` propagates each group's map once.

The grouping is integer arithmetic only: rows are bucketed by an int64 hash (a random
linear form modulo :math:`2^{64}`, exact and independent of the summation order, so every
CPU and GPU computes the same value), and every row is compared with its bucket's first
row, so a hash collision can never merge different maps (exact sort-based grouping then
takes over).

All of this reads tensors on the host (``torch.equal``, ``torch.unique``), which
``torch.vmap`` cannot batch (TorchRL's value estimators vmap the value network by
default): :func:`under_vmap` tells the fast path to take the plain form there instead.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor
from torch._C._functorch import TransformType, get_interpreter_stack

__all__ = ["distinct_rows", "distinct_slots", "grouped_nodes", "layout_groups", "map_groups", "packed_nodes", "row_slots",
           "under_vmap"]

_HASH_WEIGHTS: dict = {}
_SEED = 0x6B657973  # a fixed private generator: the global RNG is never touched
_BLOCK_BYTES = 1 << 21  # rows compared at a time: a block and its gathered copy stay in cache
_MIX = 0x9E3779B97F4A7C15 - 2**64  # odd 64-bit constant (as a signed int64) that chains the parts' hashes


def under_vmap() -> bool:
    """Whether the code runs inside ``torch.vmap`` (at any depth of ``torch.func`` transforms).

    Under ``vmap`` a tensor's values cannot be read on the host (``torch.equal``,
    ``.item()``, data-dependent shapes): the fast paths that do (:func:`layout_groups`,
    :class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet`) check this and take their plain form.

    Example:
        >>> import torch
        >>> under_vmap(), torch.vmap(lambda x: x + under_vmap())(torch.zeros(2)).tolist()
        (False, [1.0, 1.0])
    """
    return any(level.key() == TransformType.Vmap for level in get_interpreter_stack() or ())


def _hash_weights(length: int, device) -> Tensor:
    """``[length]`` fixed random odd int64 weights (the same on every machine)."""
    key = (length, str(device))
    if key not in _HASH_WEIGHTS:
        gen = torch.Generator().manual_seed(_SEED + length)
        w = torch.randint(-2**63, 2**63 - 1, (length,), generator=gen, dtype=torch.int64) | 1
        _HASH_WEIGHTS[key] = w.to(device)
    return _HASH_WEIGHTS[key]


def _as_words(t: Tensor) -> Tensor:
    """``t [B, L]`` as int64 ``[B, L']``: integers widened, 1-byte entries (masks) packed 8 per word."""
    if t.shape[1] == 0:
        return torch.zeros(t.shape[0], 0, dtype=torch.int64, device=t.device)
    if t.element_size() == 1:  # bool / uint8 / int8: the raw bytes, 8 to a word (zero padded)
        t = t.contiguous().view(torch.uint8)
        t = F.pad(t, (0, (-t.shape[1]) % 8)).view(torch.int64)
    elif t.dtype != torch.int64:
        if t.is_floating_point() or t.is_complex():
            raise TypeError(f"layout_groups hashes integer or bool map tensors, got {t.dtype}")
        t = t.to(torch.int64)
    return t


def _row_hash(parts: tuple[Tensor, ...]) -> Tensor:
    """``[B]`` int64 hash of each row of the ``[B, L_k]`` integer tensors ``parts``.

    A sum of products modulo :math:`2^{64}` (int64 wrap-around): exact, so its value does
    not depend on the order in which a kernel adds the terms.
    """
    h = None
    for t in parts:
        t = _as_words(t)
        w = _hash_weights(t.shape[1], t.device)
        x = torch.mv(t, w) if t.device.type == "cpu" else (t * w).sum(1)  # int mat-vec: CPU only
        h = x if h is None else h * _MIX + x
    return h


def _rows_equal(t: Tensor, rep: Tensor) -> bool:
    """Whether row ``b`` of ``t [B, L]`` equals row ``rep[b]`` for every ``b`` (in cache-sized blocks of rows)."""
    step = max(1, _BLOCK_BYTES // max(1, t.shape[1] * t.element_size()))
    return all(torch.equal(t[i:i + step], t[rep[i:i + step]]) for i in range(0, t.shape[0], step))


def _first_occurrence(inverse: Tensor, B: int) -> tuple[Tensor, Tensor]:
    """``(first, inverse)`` of a grouping ``inverse [B]`` (group ids ``0..U-1`` in any order),
    renumbered so that groups come in the order of their first row."""
    U = int(inverse.max()) + 1
    first = torch.full((U,), B, dtype=torch.long, device=inverse.device).scatter_reduce(
        0, inverse, torch.arange(B, device=inverse.device), "amin")
    first, order = first.sort()
    rank = torch.empty_like(order).index_put_((order,), torch.arange(U, device=order.device))
    return first, rank[inverse]


def map_groups(map_id: Tensor | None, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor
               ) -> tuple[Tensor, Tensor] | None:
    """:func:`layout_groups`' groups, read from the env's ``map_id [B]`` where given (rows with one id hold one map).

    The env knows which rows share a map by construction and says so in ``map_id``
    (:class:`~keys_rl.envs.SemanticMapEnv`, also in a stack): grouping by it needs no
    comparison of the maps and gives exactly :func:`layout_groups`' ``(first, inverse)`` (the
    same order: groups by their first row). Without ``map_id`` (tensors from elsewhere) the
    maps are compared as :func:`layout_groups` does.

    Example:
        >>> import torch
        >>> nc = torch.tensor([[0, 4], [0, 3], [0, 4]])
        >>> ei, em = torch.zeros(3, 2, 1, dtype=torch.long), torch.zeros(3, 1, dtype=torch.bool)
        >>> first, inverse = map_groups(torch.tensor([7, 2, 7]), nc, ei, em)
        >>> first.tolist(), inverse.tolist()
        ([0, 1], [0, 1, 0])
    """
    if map_id is None:
        return layout_groups(node_class, edge_index, edge_mask)
    ids = map_id.reshape(-1)
    B = ids.shape[0]
    if B < 2 or under_vmap():
        return None
    if torch.equal(ids, ids[:1].expand(B)):  # one map (a fixed training layout): no sort
        return torch.zeros(1, dtype=torch.long, device=ids.device), torch.zeros(B, dtype=torch.long, device=ids.device)
    _, group = torch.unique(ids, return_inverse=True)  # by id; renumbered below by each group's first row
    U = int(group.max()) + 1
    if U == B:
        return None
    rows = torch.arange(B, device=ids.device)
    first = torch.full((U,), B, dtype=torch.long, device=ids.device).scatter_reduce(0, group, rows, "amin")
    first, order = first.sort()
    rank = torch.empty_like(order).index_put_((order,), torch.arange(U, device=ids.device))
    return first, rank[group]


def layout_groups(node_class: Tensor, edge_index: Tensor, edge_mask: Tensor) -> tuple[Tensor, Tensor] | None:
    r"""Groups the rows of a padded map batch that hold the very same map.

    Two rows are the same map when their ``node_class``, ``edge_index`` and ``edge_mask``
    are equal entry by entry. The common case (every row equal to row 0: a fixed training
    layout) costs one comparison pass; otherwise rows are bucketed by an integer hash
    (exact, the same on every machine) and every row is then compared with its bucket's
    first row; should a hash collision put different maps in one bucket, the rows are
    grouped by sorting them instead. The groups are always exactly the sets of equal rows.

    Args:
        node_class: ``[B, N]``; edge_index: ``[B, 2, E]``; edge_mask: ``[B, E]`` (integer
            or bool tensors).

    Returns:
        ``(first, inverse)``: ``first [U]`` one row index per distinct map (the first row
        holding it, in increasing order) and ``inverse [B]`` the position in ``first`` of
        every row's map, so ``node_class[first][inverse] == node_class``; ``None`` when
        every row is its own map (nothing to share), and always under ``torch.vmap``
        (:func:`under_vmap`: the search reads the host, which ``vmap`` cannot batch).

    Example:
        >>> import torch
        >>> nc = torch.tensor([[0, 4], [0, 3], [0, 4]])
        >>> ei, em = torch.zeros(3, 2, 1, dtype=torch.long), torch.zeros(3, 1, dtype=torch.bool)
        >>> first, inverse = layout_groups(nc, ei, em)
        >>> first.tolist(), inverse.tolist()
        ([0, 1], [0, 1, 0])
    """
    B = node_class.shape[0]
    if B < 2 or under_vmap():
        return None
    parts = (node_class.reshape(B, -1), edge_index.reshape(B, -1), edge_mask.reshape(B, -1))
    # every row equal to row 0: one fused comparison per tensor (free for the broadcast views of a fixed layout)
    if all(torch.equal(t, t[:1].expand_as(t)) for t in parts):
        return torch.zeros(1, dtype=torch.long, device=node_class.device), torch.zeros(
            B, dtype=torch.long, device=node_class.device)
    first, inverse = _equal_rows(parts)
    if first.numel() == B:
        return None
    return first, inverse


def _equal_rows(parts: tuple[Tensor, ...]) -> tuple[Tensor, Tensor]:
    """``(first, inverse)`` of the groups of equal rows of the ``[B, L_k]`` integer tensors ``parts`` (hash, then check)."""
    B = parts[0].shape[0]
    _, inverse = torch.unique(_row_hash(parts), return_inverse=True)
    first, inverse = _first_occurrence(inverse, B)
    rep = first[inverse]
    if not all(_rows_equal(t, rep) for t in parts):  # a hash collision: group by sorting the rows
        rows = torch.cat([_as_words(t) for t in parts], 1)
        first, inverse = _first_occurrence(torch.unique(rows, dim=0, return_inverse=True)[1], B)
    return first, inverse


def distinct_rows(t: Tensor) -> tuple[Tensor, Tensor]:
    r"""Groups the rows of a float matrix ``t [R, L]`` that are equal bit for bit.

    The same exact method as :func:`layout_groups` (an integer hash of the rows' bits, then a
    check of every row against its group's first), so the groups are the same on every
    machine. :class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` uses it with ``dedup_nodes`` to
    find the nodes whose normalised neighbourhood weights per class are the same (blank
    poses, poses that see the same landmarks): their embeddings are the same function of
    the parameters.

    Returns:
        ``(first [U], inverse [R])`` with ``t[first][inverse]`` equal to ``t``, groups in
        the order of their first row (``U == R`` when no two rows are equal).

    Example:
        >>> import torch
        >>> first, inverse = distinct_rows(torch.tensor([[0.5, 0.0], [0.0, 1.0], [0.5, 0.0]]))
        >>> first.tolist(), inverse.tolist()
        ([0, 1], [0, 1, 0])
    """
    if t.shape[0] == 0:
        empty = torch.zeros(0, dtype=torch.long, device=t.device)
        return empty, empty
    words = {2: torch.int16, 4: torch.int32, 8: torch.int64}[t.element_size()]
    return _equal_rows((t.contiguous().view(words),))


def distinct_slots(index: Tensor, shared: bool) -> tuple[Tensor, Tensor]:
    """Each row's distinct entries of the integer matrix ``index [B, W]``, packed.

    Returns ``(slots [B', W'], back [B', W])`` with ``slots.gather(1, back)`` equal to
    ``index`` (``B' = 1`` when ``shared``: the caller knows every row to be the same);
    ``W'`` is the largest number of distinct entries in a row, and shorter rows are padded
    with 0. :class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` (``dedup_nodes``) runs its MLP on
    the slots, once per distinct embedding a row needs, and gathers the logits back.

    Example:
        >>> import torch
        >>> slots, back = distinct_slots(torch.tensor([[3, 1, 3], [2, 2, 2]]), shared=False)
        >>> slots.tolist(), back.tolist()
        ([[1, 3], [2, 0]], [[1, 0, 1], [0, 0, 0]])
    """
    if shared:
        values, back = torch.unique(index[0], return_inverse=True)
        return values[None], back[None]
    B, W = index.shape
    U = int(index.max()) + 1
    keys, back = torch.unique((index + torch.arange(B, device=index.device)[:, None] * U).reshape(-1),
                              return_inverse=True)  # sorted: by row, then by entry
    row = keys // U
    counts = torch.bincount(row, minlength=B)
    col = torch.arange(keys.numel(), device=index.device) - (counts.cumsum(0) - counts).index_select(0, row)
    slots = torch.zeros(B, int(counts.max()), dtype=index.dtype, device=index.device).index_put_(
        (row, col), keys - row * U)
    return slots, col.index_select(0, back).view(B, W)


def packed_nodes(mask: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """The nodes each row of ``mask [B, N]`` allows, packed: ``(idx [B, W], used [B, W], rows [B W])``.

    Slot ``k`` of row ``b`` is node ``idx[b, k]`` where ``used[b, k]``; ``W`` is the largest
    count of a row, and the unused slots point at node 0. ``rows`` are the flat ids
    ``b * N + idx[b, k]`` (:class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` embeds those).

    Example:
        >>> idx, used, rows = packed_nodes(torch.tensor([[True, False, True], [False, True, False]]))
        >>> idx.tolist(), used.tolist(), rows.tolist()
        ([[0, 2], [1, 0]], [[True, True], [True, False]], [0, 2, 4, 3])
    """
    B, N = mask.shape
    rank = mask.cumsum(1) - 1
    width = max(int(rank[:, -1].max()) + 1, 1)
    idx = torch.zeros(B, width + 1, dtype=torch.long, device=mask.device)
    idx.scatter_(1, torch.where(mask, rank, width), torch.arange(N, device=idx.device).expand(B, N))
    idx = idx[:, :width]  # unused slots point at node 0; their values are dropped
    used = torch.arange(width, device=idx.device) < (rank[:, -1:] + 1)
    return idx, used, (idx + (torch.arange(B, device=idx.device) * N)[:, None]).reshape(-1)


def grouped_nodes(inverse: Tensor, rows: Tensor, used: Tensor | None, N: int, U: int) -> tuple[Tensor, Tensor]:
    """The nodes of ``U`` distinct maps that flat ``rows`` (``b * N + i``) of a batch need: ``(ids, index)``.

    Row ``b`` holds map ``inverse[b]``, so its node ``i`` is node ``inverse[b] * N + i`` of the
    distinct maps; ``ids`` are those wanted (``used``; None: all), each once and in increasing
    order, and ``index [len(rows)]`` the position in ``ids`` of each entry of ``rows`` (filler
    entries: any).

    Example:
        >>> # rows 0 and 2 hold map 0, row 1 map 1 (N = 3): node 1 of rows 0 and 2 is the same node
        >>> ids, index = grouped_nodes(torch.tensor([0, 1, 0]), torch.tensor([1, 3, 7]), None, 3, 2)
        >>> ids.tolist(), index.tolist()
        ([1, 3], [0, 1, 0])
    """
    shared = inverse[rows // N] * N + rows % N  # the same node in its map's representative
    need = torch.zeros(U * N, dtype=torch.bool, device=rows.device)
    need[shared if used is None else shared[used]] = True
    ids = need.nonzero().squeeze(-1)
    pos = torch.zeros(U * N, dtype=torch.long, device=rows.device).index_put_(
        (ids,), torch.arange(ids.numel(), device=rows.device))
    return ids, pos[shared]


def row_slots(index: Tensor, B: int, distinct: bool) -> tuple[bool, Tensor, Tensor | None]:
    """``(shared, slots, back)`` of the embedding ``index`` of ``B`` rows' packed slots (:func:`packed_nodes`).

    ``shared``: every row needs the same embeddings. With ``distinct`` (the embeddings are
    distinct ones, several slots may need the same): :func:`distinct_slots`, each row's distinct
    entries and where each slot finds its own; else ``index [B, W]`` itself and None.

    Example:
        >>> row_slots(torch.tensor([3, 1, 3, 3, 1, 3]), 2, True)
        (True, tensor([[1, 3]]), tensor([[1, 0, 1]]))
    """
    index = index.view(B, -1)
    shared = B > 1 and torch.equal(index, index[:1].expand_as(index))
    if distinct:
        return (shared, *distinct_slots(index, shared))
    return shared, index, None
