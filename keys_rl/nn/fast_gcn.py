r"""The policy network's fast form: :class:`~keys_rl.nn.gcn.GCNPolicyNet`'s logits with exact shortcuts.

:class:`FastGCNPolicyNet` has the parameters, the initialisation and the ``state_dict`` of
:class:`~keys_rl.nn.gcn.GCNPolicyNet` and computes the same function: on every node
that ``action_mask`` allows, in every row not ``done``, its logits are the reference
:meth:`~keys_rl.nn.gcn.GCNPolicyNet.forward`'s up to float rounding, and so are the
gradients (``tests/test_fast_gcn.py``). It is the network :func:`keys_rl.nn.build_net`
builds for training, evaluation and checkpoints. The shortcuts:

* **Shared maps.** Rows that hold the same map (the env's ``map_id``,
  :func:`~keys_rl.nn.shared_maps.map_groups`, or where none is given the maps compared,
  :func:`~keys_rl.nn.shared_maps.layout_groups`: a fixed training layout, or evaluation
  episodes on the same held-out layouts) are propagated once; rows with the same map *and* target share their whole logits.
* **Class table.** Node features are rows of the class table, so the first layer
  aggregates per class and multiplies once:
  :math:`\mathbf{Y}\boldsymbol{\Theta} = (\mathbf{T}\boldsymbol{\Theta})[c]` with
  :math:`\mathbf{T}` the ``[C, d]`` class table and :math:`c` the node classes, so
  :math:`\hat{\mathbf{D}}^{-1/2}\hat{\mathbf{A}}\hat{\mathbf{D}}^{-1/2}\mathbf{Y}\boldsymbol{\Theta}
  = \mathbf{W}(\mathbf{T}\boldsymbol{\Theta})` where :math:`W_{ic}` sums the normalised
  edge weights from node :math:`i`'s neighbours (and itself) of class :math:`c`. Later
  layers scatter messages along the edges, only into the nodes whose embedding is needed.
* **Only the logits that are used.** The MLP runs on the nodes allowed by
  ``action_mask`` (logits elsewhere are 0 and meaningless: the distribution masks them),
  and rows whose episode is already ``done`` (optional input) are skipped entirely —
  inside a batched rollout they get placeholder logits 0, and their action is never used.
  The first MLP layer on :math:`[\mathbf{z}_i \,\|\, \mathbf{z}_{\mathrm{target}}]` is split
  into a node half, computed once per distinct (map, node), and a target half, once per row.

Under ``torch.vmap`` (TorchRL's value estimators vmap the value network by default) the
shortcuts cannot run: they read tensors on the host to find shared maps and the nodes
that need a logit. There (:func:`~keys_rl.nn.shared_maps.under_vmap`) :meth:`~FastGCNPolicyNet.forward`
and :meth:`~FastGCNPolicyNet.embed` take the reference forms of
:class:`~keys_rl.nn.gcn.GCNPolicyNet`, which have no data-dependent shapes, with the same
0 outside ``action_mask`` and on done rows: the same outputs up to float rounding
(``tests/test_shared_maps.py``).

With ``history=True`` the first layer's input is :math:`[\mathbf{Y} \,\|\, \mathbf{H}]`, so
:math:`\hat{\mathbf{A}}_n[\mathbf{Y} \,\|\, \mathbf{H}]\boldsymbol{\Theta} = \mathbf{W}(\mathbf{T}\boldsymbol{\Theta}_Y)
+ \hat{\mathbf{A}}_n\mathbf{H}\boldsymbol{\Theta}_H` (the class-table term, then the history term scattered
along the edges). With one GCN layer (the paper's) the history term is zero at every node whose closed
neighbourhood holds no nonzero history row, so the logits are the memoryless ones there, shared by the rows of a
(map, target) as above; only the nodes the history reaches are recomputed (:mod:`keys_rl.nn.history_delta`).
Deeper GCNs with history propagate every row on its own.
"""

from __future__ import annotations

from functools import partial

import torch
from torch import Tensor

from keys_rl.nn.gcn import GCNPolicyNet, gcn_norm
from keys_rl.nn.history_delta import HistoryDelta
from keys_rl.nn.map_cache import map_cache
from keys_rl.nn.shared_maps import (distinct_rows, grouped_nodes, layout_groups, map_groups, packed_nodes, row_slots,
                                    under_vmap)

__all__ = ["FastGCNPolicyNet"]


class FastGCNPolicyNet(HistoryDelta, GCNPolicyNet):
    r""":class:`~keys_rl.nn.gcn.GCNPolicyNet` computed with the shortcuts of this module.

    Same arguments, parameters and ``state_dict``; :meth:`forward` returns the reference
    forward's logits (up to float rounding) on the nodes allowed by ``action_mask`` of the
    rows not ``done``, and 0 elsewhere.

    Shapes:
        - **node_class:** ``[*, N]`` int64 class ids
        - **edge_index:** ``[*, 2, E]``; **edge_mask:** ``[*, E]``
        - **target:** ``[*]`` class id of the target
        - **action_mask:** ``[*, N]`` nodes whose logits are needed
        - **done:** ``[*, 1]`` or ``None``; rows already done are skipped
        - **map_id:** ``[*]`` or ``None``: rows with one id hold one map (the env's; None: the maps are compared)
        - **history:** ``[*, N, 3]`` float (``history=True`` only)
        - **output:** logits ``[*, N]`` (0 outside ``action_mask`` and on done rows)

    Example:
        >>> import torch
        >>> ref = GCNPolicyNet(torch.randn(5, 8).index_fill(0, torch.tensor([0]), 0.0))
        >>> fast = FastGCNPolicyNet(ref.class_vectors)
        >>> _ = fast.load_state_dict(ref.state_dict())
        >>> maps = (torch.tensor([[0, 0, 3, 4]] * 2), torch.tensor([[[0, 2, 3], [1, 0, 1]]] * 2),
        ...         torch.ones(2, 3, dtype=torch.bool))  # two rows, the same map
        >>> target, mask = torch.tensor([1, 2]), torch.tensor([[True, True, False, False], [True, False, False, False]])
        >>> torch.allclose(fast(*maps, target, mask)[mask], ref(*maps, target, mask)[mask], atol=1e-6)
        True
        >>> bool((fast(*maps, target, mask)[~mask] == 0).all())
        True
    """

    def __init__(self, *args, dedup_nodes: bool = False, **kwargs):
        """:class:`GCNPolicyNet`'s arguments; ``dedup_nodes`` (``compute=fastest``): the MLP once per distinct node
        embedding of a row (:meth:`_logits`; one GCN layer without history, else ignored). ``dedup_layouts`` (one
        GCN pass per distinct map, :meth:`embed`) and ``cache_maps`` (:mod:`keys_rl.nn.map_cache`) are on; tests
        turn them off."""
        super().__init__(*args, **kwargs)
        self.dedup_nodes, self.dedup_layouts, self.cache_maps = bool(dedup_nodes), True, True

    def embed(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor | None = None,
              used: Tensor | None = None, dedup: bool | None = None) -> Tensor:
        r"""The GCN embeddings :math:`\mathbf{z}_i` (after the last ReLU): :meth:`GCNPolicyNet.embed`'s, of ``rows``.

        Rows of the batch that hold the same map (:func:`layout_groups`: a fixed training
        layout, or evaluation episodes on the same held-out layouts) are propagated once;
        every row then gathers its map's embeddings. The embedding of a node depends only
        on its own map, so this is the same computation (gradients flow back through the
        shared embedding, summed over the rows that use it).

        Args:
            node_class: ``[B, N]``; edge_index: ``[B, 2, E]``; edge_mask: ``[B, E]``.
            rows: flat node ids ``b * N + i`` to return (default: all ``B * N``).
            used: ``[len(rows)]`` bool, which entries of ``rows`` are wanted (default: all);
                the others are filler (their output is undefined) and may repeat ids.
                Wanted ids must be unique.
            dedup: share the work between rows holding the same map (default:
                :attr:`dedup_layouts`, True); False propagates every row on its own.

        Returns:
            ``[len(rows), F]`` (or ``[B, N, F]`` when ``rows`` is None).
        """
        B, N = node_class.shape
        if under_vmap():  # the reference form: no host reads, no data-dependent shapes
            z = GCNPolicyNet.embed(self, node_class, edge_index, edge_mask)
            return z if rows is None else z.reshape(B * N, -1).index_select(0, rows)
        if rows is None:
            groups = layout_groups(node_class, edge_index, edge_mask) if (
                self.dedup_layouts if dedup is None else dedup) else None
            if groups is None:
                return self._embed(node_class, edge_index, edge_mask, None, None)
            first, inverse = groups
            maps = (node_class[first], edge_index[first], edge_mask[first])
            return self._embed(*maps, None, None).view(first.numel(), N, -1).index_select(0, inverse)
        x, index = self.embed_unique(node_class, edge_index, edge_mask, rows, used, dedup)
        return x.index_select(0, index)

    def embed_unique(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor,
                     used: Tensor | None = None, dedup: bool | None = None) -> tuple[Tensor, Tensor]:
        """:meth:`embed` of ``rows`` as ``(x [R, F], index [len(rows)])`` with ``embed(...) == x[index]``.

        ``x`` holds each distinct (map, node) once, so per-node work after the GCN (the
        node half of the first MLP layer) can run on ``x`` before the gather (under
        ``torch.vmap``: ``x`` is ``embed(...)`` itself and ``index`` the identity).
        """
        if under_vmap():
            return self.embed(node_class, edge_index, edge_mask, rows), torch.arange(rows.numel(), device=rows.device)
        groups = layout_groups(node_class, edge_index, edge_mask) if (
            self.dedup_layouts if dedup is None else dedup) else None
        return self._embed_grouped((node_class, edge_index, edge_mask), groups, rows, used)

    def _embed_grouped(self, maps: tuple[Tensor, Tensor, Tensor], groups: tuple[Tensor, Tensor] | None, rows: Tensor,
                       used: Tensor | None, history: Tensor | None = None, table: Tensor | None = None,
                       distinct: bool = False) -> tuple[Tensor, Tensor]:
        r""":meth:`embed_unique` with the groups already known.

        ``groups``: ``(first, inverse)`` with ``maps[k][first]`` the distinct maps and
        ``inverse[b]`` the one of row ``b`` (``rows`` are ``b * N + i``); ``maps`` may hold
        more rows than the batch (only ``first`` is read). None: ``maps`` row ``b`` is row
        ``b``'s map, propagated on its own (the only form that takes ``history [B, N, 3]``).
        ``table [C, m]``: instead of the GCN embedding, the propagated class table
        :math:`\hat{\mathbf{A}}_n (\mathrm{table}[c])` (the similarity feature's :math:`\mathbf{g}`).
        ``distinct`` (one GCN layer, no ``history``): ``x`` holds each distinct embedding once, not each
        distinct (map, node) (:meth:`_embed_distinct`).
        """
        if distinct:
            embed = partial(self._embed_distinct, table)
        else:
            embed = self._embed if table is None else partial(self._propagate_class_table, table)
        if groups is None:
            if distinct:
                return embed(*maps, rows, used)
            return embed(*maps, rows, used, history), torch.arange(rows.numel(), device=rows.device)
        N = maps[0].shape[1]
        first, inverse = groups
        U = first.numel()
        maps = tuple(t[first] for t in maps)
        ids, index = self._maps_cached("nodes", (inverse, rows, used, N, U), partial(grouped_nodes, inverse, rows, used,
                                                                                     N, U))
        if distinct:
            x, inverse = embed(*maps, ids, None)
            return x, inverse.index_select(0, index)
        return embed(*maps, ids, None), index

    def _embed_distinct(self, table: Tensor | None, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor,
                        rows: Tensor, used: Tensor | None) -> tuple[Tensor, Tensor]:
        r"""One GCN layer's embeddings of the flat nodes ``rows`` as ``(x [U, F], inverse [len(rows)])``, one per
        distinct row of the class weights :math:`W` (see :meth:`_propagate_table`).

        A node's embedding :math:`\mathrm{relu}(W_i (\mathbf{T}\boldsymbol{\Theta}) + \mathbf{b})` depends on the
        map only through its row :math:`W_i` (its neighbours' normalised edge weights summed per class), so nodes
        with equal rows (:func:`distinct_rows`, bit for bit: blank poses, poses that see the same landmarks the
        same way) have the same embedding, as a function of the parameters too. Only the columns of classes with a
        nonzero word vector count: the others (the pose nodes' class) have zero rows in every table the weights
        multiply (:math:`\mathbf{T}\boldsymbol{\Theta}`, the similarity's tables), so they add nothing. ``table
        [C, m]``: the propagated class table instead (the similarity feature's :math:`\mathbf{g}`), grouped the same
        way.
        """
        weight, words, inverse = self._distinct_class_weights(node_class, edge_index, edge_mask, rows, used)
        if table is None:
            h = self._word_term(self.class_vectors.index_select(0, words))  # history 0 here
            return torch.relu(weight @ h + self.convs[0].bias), inverse
        return weight @ table.index_select(0, words), inverse

    def word_class_weights(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor,
                           used: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """``(W [len(rows), C'], words [C'])``: the class weights (:meth:`_class_weights`) of the flat nodes ``rows``
        of maps ``[B, N]``, on the ``C'`` classes ``words`` that have a nonzero word vector; what
        :meth:`_embed_distinct` groups (``benchmarks/distinct_nodes.py`` counts its distinct rows)."""
        weight = self._map_class_weights(node_class, edge_index, edge_mask, rows, used)
        words = self.class_vectors.ne(0).any(1).nonzero().squeeze(-1)  # classes with a word vector
        return weight.index_select(1, words), words

    def _distinct_class_weights(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor,
                                used: Tensor | None) -> tuple[Tensor, Tensor, Tensor]:
        """``(W' [U, C'], words [C'], inverse [len(rows)])``: the distinct rows of :meth:`word_class_weights`' ``W``
        (:func:`distinct_rows`), with ``W'[inverse] == W``; kept for the next call on the same map and nodes."""
        def compute():
            weight, words = self.word_class_weights(node_class, edge_index, edge_mask, rows, used)
            first, inverse = distinct_rows(weight)
            return weight.index_select(0, first), words, inverse

        words = self.class_vectors.ne(0).any(1)
        return self._maps_cached("distinct", (node_class, edge_index, edge_mask, rows, used, words), compute)

    def _map_class_weights(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor | None,
                           used: Tensor | None) -> Tensor:
        """``W [len(rows), C]`` (:meth:`_class_weights`) of the flat nodes ``rows`` (None: all) of maps ``[B, N]``, for
        the ``C`` classes of the class table; kept for the next call on the same maps and nodes."""
        def compute():
            tgt, src, w, self_w = gcn_norm(edge_index, edge_mask, node_class.shape[1])
            return self._class_weights(self.class_vectors.shape[0], node_class.reshape(-1), tgt, src, w, self_w, rows,
                                       used)

        C = self.class_vectors.shape[0]
        return self._maps_cached("weights", (node_class, edge_index, edge_mask, rows, used, C), compute)

    def _maps_cached(self, name: str, inputs: tuple, compute):
        """``compute()``, kept in this network's :func:`~keys_rl.nn.map_cache.map_cache` with :attr:`cache_maps`
        (its value depends on ``inputs`` alone: the maps, the node ids, the class table's size or words)."""
        return map_cache(self).get(name, inputs, compute) if self.cache_maps else compute()

    def _word_term(self, vectors: Tensor) -> Tensor:
        r"""The first GCN layer's linear map of word vectors ``[C, d]``: :math:`\mathbf{Y}\boldsymbol{\Theta}`, or with
        ``history`` its word-vector part :math:`\mathbf{Y}\boldsymbol{\Theta}_Y` (the input is :math:`[\mathbf{Y} \,\|\,
        \mathbf{H}]`)."""
        lin = self.convs[0].lin
        return vectors @ lin.weight[:, :self.embedding_dim].T if self.history else lin(vectors)

    def _propagate_class_table(self, table: Tensor, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor,
                               rows: Tensor, used: Tensor | None, history: Tensor | None = None) -> Tensor:
        r""":math:`\hat{\mathbf{A}}_n (\mathrm{table}[c])` ``[len(rows), m]`` at the flat nodes ``rows`` of maps ``[B, N]``."""
        return self._map_class_weights(node_class, edge_index, edge_mask, rows, used) @ table

    def _embed(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor | None,
               used: Tensor | None, history: Tensor | None = None) -> Tensor:
        """:meth:`embed` of every row on its own (with ``history [B, N, 3]`` when the network reads it)."""
        B, N = node_class.shape
        norm = gcn_norm(edge_index, edge_mask, N) if len(self.convs) > 1 or history is not None else None
        last = len(self.convs) - 1
        x = None
        for k, conv in enumerate(self.convs):
            out_rows, out_used = (rows, used) if k == last else (None, None)
            if k == 0:  # node features are rows of the class table: aggregate per class, then multiply
                h = self._word_term(self.class_vectors)  # [C, F] ([Y || H] Theta = Y Theta_Y + H Theta_H with history)
                x = self._map_class_weights(node_class, edge_index, edge_mask, out_rows, out_used) @ h
                if self.history and history is not None:  # None: the memoryless embedding (history 0), see _history_logits
                    hist = self._checked_history(history, (B, N)).reshape(B * N, -1)
                    x = x + self._propagate_sparse(hist, *norm, out_rows, out_used)
            else:
                x = self._propagate_edges(conv.lin(x), *norm, out_rows, out_used)
            x = torch.relu(x + conv.bias)
        return x.view(B, N, -1) if rows is None else x

    @staticmethod
    def _select(tgt, src, w, self_w, rows, used, num_nodes):
        """Restricts directed edges to targets in ``rows[used]``; renumbers targets to positions in ``rows``."""
        if rows is None:
            return tgt, src, w, self_w, None
        pos = torch.full((num_nodes,), -1, dtype=torch.long, device=tgt.device)
        slots = torch.arange(rows.numel(), device=tgt.device)
        if used is None:
            pos[rows] = slots
        else:
            pos[rows[used]] = slots[used]
        t = pos[tgt]
        keep = t >= 0
        return t[keep], src[keep], w[keep], self_w[rows], rows

    def _propagate_table(self, h, cls, tgt, src, w, self_w, rows, used):
        return self._class_weights(h.shape[0], cls, tgt, src, w, self_w, rows, used) @ h

    def _class_weights(self, C, cls, tgt, src, w, self_w, rows, used):
        """``W [len(rows), C]``: each node's normalised edge weights from its neighbours (and itself), summed per class."""
        t, s, ww, sw, rows = self._select(tgt, src, w, self_w, rows, used, cls.numel())
        own = cls if rows is None else cls[rows]
        R = own.numel()
        weight = torch.zeros(R * C, dtype=w.dtype, device=w.device)
        weight.index_add_(0, t * C + cls[s], ww)
        weight.index_add_(0, torch.arange(R, device=w.device) * C + own, sw)
        return weight.view(R, C)

    def _propagate_edges(self, x, tgt, src, w, self_w, rows, used):
        t, s, ww, sw, rows = self._select(tgt, src, w, self_w, rows, used, x.shape[0])
        own = x if rows is None else x.index_select(0, rows)
        return (own * sw[:, None]).index_add(0, t, x.index_select(0, s) * ww[:, None])

    def forward(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, target: Tensor, action_mask: Tensor,
                done: Tensor | None = None, map_id: Tensor | None = None, history: Tensor | None = None) -> Tensor:
        if under_vmap():  # the reference forward (no host reads), with the fast form's zeros
            logits = super().forward(node_class, edge_index, edge_mask, target, history=history)
            keep = action_mask if done is None else action_mask & ~done.reshape(*action_mask.shape[:-1], 1)
            return torch.where(keep, logits, 0.0)
        batch_shape, N = node_class.shape[:-1], node_class.shape[-1]
        node_class = node_class.reshape(-1, N)
        edge_index = edge_index.reshape(-1, 2, edge_index.shape[-1])
        edge_mask = edge_mask.reshape(-1, edge_mask.shape[-1])
        target, action_mask = target.reshape(-1), action_mask.reshape(-1, N)
        map_id = None if map_id is None else map_id.reshape(-1)
        if self.history:
            history = self._checked_history(history, node_class.shape)
        else:
            history = None
        if done is not None:
            active = ~done.reshape(-1)
            if not active.all():
                logits = torch.zeros(action_mask.shape, dtype=self.class_vectors.dtype, device=node_class.device)
                if active.any():
                    idx = active.nonzero().squeeze(-1)
                    part = self.forward(node_class[idx], edge_index[idx], edge_mask[idx], target[idx], action_mask[idx],
                                        map_id=None if map_id is None else map_id[idx],
                                        history=None if history is None else history[idx])
                    logits = logits.index_put((idx,), part)
                return logits.view(*batch_shape, N)
        maps = (node_class, edge_index, edge_mask)
        if history is not None and len(self.convs) > 1:  # deeper GCNs: every row on its own
            return self._logits(maps, None, target, action_mask, history).reshape(*batch_shape, N)
        groups = map_groups(map_id, *maps) if self.dedup_layouts else None  # by the env's map ids, where given
        if history is not None:
            return self._history_logits(maps, groups, target, action_mask, history).reshape(*batch_shape, N)
        return self._logits(maps, groups, target, action_mask).reshape(*batch_shape, N)

    def _logits(self, maps: tuple[Tensor, Tensor, Tensor], groups: tuple[Tensor, Tensor] | None, target: Tensor,
                action_mask: Tensor, history: Tensor | None = None) -> Tensor:
        """Logits ``[B, N]`` of the rows of ``target [B]`` and ``action_mask [B, N]``; ``maps`` and ``groups`` as
        in :meth:`_embed_grouped` (found once per :meth:`forward`, handed down instead of searched again)."""
        B, N = action_mask.shape
        distinct = self.dedup_nodes and history is None and len(self.convs) == 1
        if groups is not None:
            # rows with the same map and target have the same logits: run each pair once, on the
            # union of its rows' masks, and give every row its pair's logits on its own mask (with
            # dedup_nodes, a target-blind net's rows of one map are one pair: the target changes nothing)
            blind = distinct and self.target_blind and self.target_similarity is None
            pair, inverse = torch.unique(groups[1] * (self.num_classes + 1) + (0 if blind else target),
                                         return_inverse=True)
            if pair.numel() < B:
                rep = torch.full((pair.numel(),), B, dtype=torch.long, device=target.device).scatter_reduce(
                    0, inverse, torch.arange(B, device=target.device), "amin")
                # counts in float32 (exact to 2**24 rows), whose index_add is vectorised (int32's is not: 4x slower)
                union = torch.zeros(pair.numel(), N, dtype=torch.float32, device=target.device).index_add_(
                    0, inverse, action_mask.view(torch.uint8).to(torch.float32)) > 0
                part = self._logits(maps, (groups[0], groups[1][rep]), target[rep], union)
                return torch.where(action_mask, part.index_select(0, inverse), 0.0)
        # the nodes that need a logit, packed per row: slot k of row b is node idx[b, k]
        idx, used, rows = self._maps_cached("packed", (action_mask,), partial(packed_nodes, action_mask))
        width = idx.shape[1]
        x, index = self._embed_grouped(maps, groups, rows, used.reshape(-1), history, distinct=distinct)
        zt = self.embed_target(target)  # [B, F]
        first, F = self.mlp[0], x.shape[-1]
        # f1([z_i || z_t]) = W_node z_i + (W_target z_t + b): the node half once per distinct (map, node),
        # shared by the rows (targets) that need it, the target half once per row
        node_part, target_part = x @ first.weight[:, :F].T, (zt @ first.weight[:, F:].T + first.bias)[:, None]
        # shared: every row needs the same nodes; with distinct, x holds distinct embeddings: each row runs the MLP
        # once per embedding it needs (back: each slot's)
        shared, index, back = self._maps_cached("slots", (index, B, distinct), partial(row_slots, index, B, distinct))
        if shared:  # broadcast
            hid = node_part[index[0]][None] + target_part
        else:
            hid = node_part.index_select(0, index.reshape(-1)).view(*index.shape, -1) + target_part
        if self.target_similarity is not None:  # + W_s s_i, g = A_n Y V once per distinct (map, node) like x
            sim = self.target_similarity
            g = self._embed_grouped(maps, groups, rows, used.reshape(-1), table=sim.node_table(self.class_vectors),
                                    distinct=distinct)[0]
            g = g[index[0]] if shared else g.index_select(0, index.reshape(-1)).view(*index.shape, -1)  # as for x
            hid = hid + sim.lin(sim.combine(g, sim.target_vectors(self.class_vectors, target)))
        rows_shape = hid.shape[:-1]
        hid = self._head(hid.reshape(-1, hid.shape[-1])).view(rows_shape)
        if distinct:  # back to one logit per slot
            hid = hid.gather(1, back.expand(B, width))
        logits = torch.zeros(B, N + 1, dtype=hid.dtype, device=hid.device)  # column N collects unused slots
        return logits.scatter(1, torch.where(used, idx, N), hid)[:, :N]

    def _head(self, hid: Tensor) -> Tensor:
        """The MLP after its first layer's pre-activation ``hid [R, H]``: logits ``[R, 1]``."""
        # the layers on 2-d inputs, so each output is a fresh tensor and its ReLU runs in place (on the 3-d output
        # of a Linear, a view, the in-place ReLU costs the backward pass copies); the first ReLU is out of place
        # (hid is a view of the sum); the same logits and gradients bit for bit (checked with threads=1)
        for k, layer in enumerate(self.mlp[1:]):
            hid = layer(torch.relu(hid) if k == 0 else torch.relu_(hid))
        return hid
