r"""Where the history features change a one-layer GCN's embeddings: the messages of the nonzero history rows.

With ``history=True`` the first GCN layer reads :math:`[\mathbf{Y} \,\|\, \mathbf{H}]`, so its
pre-activation is :math:`\hat{\mathbf{A}}_n\mathbf{Y}\boldsymbol{\Theta}_Y + \hat{\mathbf{A}}_n\mathbf{H}\boldsymbol{\Theta}_H`.
The second term is zero at every node :math:`i` whose closed neighbourhood
:math:`\{i\} \cup \mathcal{N}(i)` holds no nonzero history row: there the embedding (and with a
single GCN layer the logit) is exactly the memoryless one, the same for every row holding the
same map and target. After a few goals only a few dozen of a paper map's 1,500 nodes have a
nonzero history row (visited poses, checked landmarks), so
:meth:`~keys_rl.nn.FastGCNPolicyNet.forward` computes the memoryless logits once per distinct
(map, target) and recomputes only the nodes :func:`history_messages` reaches
(``tests/test_history.py`` checks the logits and gradients against the reference).

Example:
    >>> import torch
    >>> from keys_rl.nn.gcn import gcn_norm
    >>> ei, em = torch.tensor([[[0, 1], [1, 2]]]), torch.ones(1, 2, dtype=torch.bool)  # a chain 0 - 1 - 2 - 3
    >>> norm = gcn_norm(ei, em, 4)
    >>> history = torch.zeros(2, 4, 3)
    >>> history[1, 0, 0] = 1.0  # row 1 (the same map) visited node 0
    >>> entry, to, frm, weight = history_messages(history, torch.tensor([0, 0]), *norm)
    >>> entry.tolist(), sorted(to.tolist())  # node 0 of row 1 (flat 4) reaches itself and node 1 (flat 5)
    ([4], [4, 5])
"""

from __future__ import annotations

import torch
from torch import Tensor

from keys_rl.nn.gcn import gcn_norm

__all__ = ["HistoryDelta", "history_messages"]


def history_messages(history: Tensor, inverse: Tensor, tgt: Tensor, src: Tensor, w: Tensor, self_w: Tensor
                     ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    r"""The messages :math:`\hat{A}_{n,ij} \mathbf{h}_j` of the nonzero history rows :math:`\mathbf{h}_j`, self-loops included.

    Args:
        history: ``[B, N, f]`` per-row node features.
        inverse: ``[B]`` the distinct map of each row (``layout_groups``' second output; ``arange(B)``
            when every row is its own map).
        tgt, src, w, self_w: :func:`~keys_rl.nn.gcn.gcn_norm` of the ``U`` distinct maps (flat ids ``u * N + i``).

    Returns:
        ``(entry, to, frm, weight)``: ``entry [S]`` the flat ids ``b * N + j`` of the nonzero history
        rows; for each message ``k``, its target ``to[k]`` (flat ``b * N + i``), its source ``entry[frm[k]]``
        and its weight ``weight[k]``. The nodes in ``to`` are exactly those whose first-layer history
        term can be nonzero.
    """
    B, N = history.shape[:2]
    dev = history.device
    entry = history.ne(0).any(-1).reshape(-1).nonzero().squeeze(-1)  # [S]
    row, node = entry // N, entry % N
    shared = inverse[row] * N + node  # the same node in its map's representative
    count = torch.bincount(src, minlength=self_w.numel())
    start = count.cumsum(0) - count
    order = torch.argsort(src, stable=True)  # directed edges grouped by source
    deg = count[shared]
    frm = torch.repeat_interleave(torch.arange(entry.numel(), device=dev), deg)
    offset = torch.arange(frm.numel(), device=dev) - (deg.cumsum(0) - deg)[frm]
    edge = order[start[shared][frm] + offset]
    to = row[frm] * N + tgt[edge] % N
    self_loop = torch.arange(entry.numel(), device=dev)
    return entry, torch.cat([entry, to]), torch.cat([self_loop, frm]), torch.cat([self_w[shared], w[edge]])


class HistoryDelta:
    """The history's part of :class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet` (a mixin of it): the first layer's
    history term and the logits of the nodes it reaches, on top of the memoryless logits."""

    def _history_term(self, hist: Tensor) -> Tensor:
        r"""The first layer's input term :math:`\mathbf{h}_j \boldsymbol{\Theta}_H` of some nodes' history rows
        ``hist [S, 3]``."""
        return hist @ self.convs[0].lin.weight[:, self.embedding_dim:].T

    def _propagate_sparse(self, values, tgt, src, w, self_w, rows, used):
        """:meth:`_propagate_edges` of the history term (:meth:`_history_term`) of ``values [B N, f]``, reading only
        the nonzero rows of ``values`` (the history features: a few visited poses and checked landmarks per map)."""
        t, s, ww, sw, rows = self._select(tgt, src, w, self_w, rows, used, values.shape[0])
        nonzero = values.ne(0).any(-1)
        ids = nonzero.nonzero().squeeze(-1)
        h = self._history_term(values.index_select(0, ids))  # [S, out]
        pos = torch.full((values.shape[0],), -1, dtype=torch.long, device=values.device).index_put_(
            (ids,), torch.arange(ids.numel(), device=values.device))
        own_pos = pos if rows is None else pos.index_select(0, rows)
        keep_own = own_pos >= 0
        out = torch.zeros(own_pos.numel(), h.shape[1], dtype=h.dtype, device=h.device)
        own = keep_own.nonzero().squeeze(-1)
        out = out.index_put((own,), h.index_select(0, own_pos[own]) * sw[own, None])
        keep = nonzero.index_select(0, s)
        return out.index_add(0, t[keep], h.index_select(0, pos.index_select(0, s[keep])) * ww[keep, None])

    def _history_logits(self, maps: tuple[Tensor, Tensor, Tensor], groups: tuple[Tensor, Tensor] | None,
                        target: Tensor, action_mask: Tensor, history: Tensor) -> Tensor:
        """:meth:`_logits` with ``history [B, N, 3]`` for one GCN layer: the memoryless logits, shared by the rows
        of each (map, target), then the nodes the history reaches (:func:`history_messages`) recomputed."""
        B, N = action_mask.shape
        logits = self._logits(maps, groups, target, action_mask)  # history 0: exact where no history row reaches
        first, inverse = groups if groups is not None else (torch.arange(B, device=target.device),) * 2
        unique = tuple(t[first] for t in maps)
        tgt, src, w, self_w = gcn_norm(unique[1], unique[2], N)
        history = self._checked_history(history, (B, N))
        entry, to, frm, weight = history_messages(history, inverse, tgt, src, w, self_w)
        keep = action_mask.reshape(-1)[to]
        to, frm, weight = to[keep], frm[keep], weight[keep]
        if to.numel() == 0:
            return logits
        ids, slot = torch.unique(to, return_inverse=True)  # the nodes whose logit the history changes
        conv, table = self.convs[0], self._word_term(self.class_vectors)
        values = self._history_term(history.reshape(B * N, -1).index_select(0, entry))  # [S, F]
        x = torch.zeros(ids.numel(), values.shape[1], dtype=values.dtype, device=values.device).index_add(
            0, slot, values.index_select(0, frm) * weight[:, None])
        shared, back = torch.unique(inverse[ids // N] * N + ids % N, return_inverse=True)
        x = x + self._propagate_table(table, unique[0].reshape(-1), tgt, src, w, self_w, shared, None)[back]
        z = torch.relu(x + conv.bias)
        lin, F = self.mlp[0], z.shape[-1]
        target_part = self.embed_target(target) @ lin.weight[:, F:].T + lin.bias
        hid = z @ lin.weight[:, :F].T + target_part.index_select(0, ids // N)
        return logits.reshape(-1).index_put((ids,), self._head(hid).squeeze(-1)).view(B, N)
