r"""The paper's policy network: one Kipf GCN layer over word vectors, then an MLP per node.

Every node :math:`i` of a map carries the frozen word vector :math:`\mathbf{y}_i` of its
class (pose nodes: the zero vector). The network ("A Graph Convolutional Network as
Policy Network" in the paper) computes

.. math::

    \mathbf{Z} = \mathrm{ReLU}\big(\hat{\mathbf{D}}^{-1/2}\hat{\mathbf{A}}\hat{\mathbf{D}}^{-1/2}
        \mathbf{Y}\boldsymbol{\Theta} + \mathbf{b}\big), \qquad
    \mathbf{z}_{\mathrm{target}} = \mathrm{ReLU}(\mathbf{y}_{\mathrm{target}}\boldsymbol{\Theta}),
    \qquad p_i = f_3(\mathrm{ReLU}(f_2(\mathrm{ReLU}(f_1(
        [\mathbf{z}_i \,\|\, \mathbf{z}_{\mathrm{target}}])))))

with :math:`\hat{\mathbf{A}} = \mathbf{A} + \mathbf{I}` the adjacency of the *undirected*
map graph with self-loops, :math:`\hat{D}_{ii} = \sum_j \hat{A}_{ij}`, and
:math:`f_1: 128 \to 64`, :math:`f_2: 64 \to 32`, :math:`f_3: 32 \to 1`. The logits
:math:`p_i` parametrise a categorical distribution over the nodes; only nodes allowed
by ``action_mask`` (unvisited poses) can be drawn.

Decisions the paper leaves open:

* **Bias.** The GCN layer has a bias :math:`\mathbf{b}` (PyG ``GCNConv``'s default, which
  the paper used). The target embedding follows the paper's formula literally, without
  the bias (``target_bias=False``); ``target_bias=True`` adds it, which is the same as
  embedding the target as an isolated graph node.
* **Deeper variants** (``gcn_channels`` with several entries): every GCN layer is
  followed by a ReLU; the target passes through the same weight matrices, each followed
  by a ReLU (again an isolated node).

Propagation is hand-batched over the padded batch (no PyG ``Data``): the edges of all
rows are flattened into one graph of ``B * N`` nodes (padding edges dropped, padding
nodes isolated). The first layer exploits that node features are rows of the class
table: :math:`\mathbf{Y}\boldsymbol{\Theta} = (\mathbf{T}\boldsymbol{\Theta})[c]`
with :math:`\mathbf{T}` the ``[C, d]`` class table and :math:`c` the node classes, so
:math:`\hat{\mathbf{D}}^{-1/2}\hat{\mathbf{A}}\hat{\mathbf{D}}^{-1/2}\mathbf{Y}\boldsymbol{\Theta}
= \mathbf{W}(\mathbf{T}\boldsymbol{\Theta})` where :math:`W_{ic}` sums the normalised
edge weights from node :math:`i`'s neighbours (and itself) of class :math:`c`. Later
layers scatter messages along the edges. ``tests/test_models.py`` checks both against
PyG ``GCNConv`` with the same weights. The layer's parameters are named like
``GCNConv``'s (``lin.weight`` ``[out, in]``, ``bias``), so
``GCNConv(d, 64).load_state_dict(net.convs[0].state_dict())`` works.

Work is spent only where it matters: the MLP runs on nodes allowed by ``action_mask``
(logits elsewhere are 0 and meaningless: the distribution masks them), and rows whose
episode is already ``done`` (optional input) are skipped entirely — inside a batched
rollout they get placeholder logits 0, and their action is never used.

Example:
    >>> import torch
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.nn.gcn import GCNPolicyNet, make_actor
    >>> from keys_rl.world import class_vectors
    >>> env = SemanticMapEnv(batch_size=2, seed=0)
    >>> net = GCNPolicyNet(class_vectors(env.ontology.classes))
    >>> actor = make_actor(net)
    >>> td = actor(env.reset())
    >>> td["logits"].shape, td["action"].shape, bool(td["action_mask"].gather(1, td["action"][:, None]).all())
    (torch.Size([2, 1500]), torch.Size([2]), True)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, ProbabilisticTensorDictSequential, TensorDictModule, TensorDictModuleBase
from torch import Tensor, nn
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from keys_rl import keys as K
from keys_rl.errors import ConfigError
from keys_rl.masks import UNDERFLOW, any_true, host_reads_are_cheap, masked_exp, outside, rows_any, support_width

__all__ = ["EpisodeParamsCache", "GCNLayer", "GCNPolicyNet", "POLICY_IN_KEYS", "WaveUniforms", "build_actor",
           "gcn_normalization", "InverseCDFMaskedCategorical", "layout_groups", "make_actor", "policy_net"]

#: observation keys the policy network reads, in the order of :meth:`GCNPolicyNet.forward`
POLICY_IN_KEYS = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK, K.DONE)


class GCNLayer(nn.Module):
    r"""Parameters of one Kipf graph convolution, laid out like PyG's ``GCNConv``.

    Holds :math:`\boldsymbol{\Theta}` as ``lin.weight`` (``[out, in]``, Glorot-uniform
    initialised) and the bias ``bias`` (zeros). The propagation itself lives in
    :class:`GCNPolicyNet` (it is batched over padded maps).

    Args:
        in_channels: input feature size.
        out_channels: output feature size.
    """

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.lin = nn.Linear(in_channels, out_channels, bias=False)
        self.bias = nn.Parameter(torch.zeros(out_channels))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.xavier_uniform_(self.lin.weight)
        nn.init.zeros_(self.bias)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}"


def gcn_normalization(edge_index: Tensor, edge_mask: Tensor, num_nodes: int):
    r"""Flattens a padded batch of undirected graphs and computes Kipf's normalisation.

    Each stored edge ``(u, v)`` stands for both directions; self-loops given in
    ``edge_index`` are ignored (one self-loop per node is always added, as PyG's
    ``add_remaining_self_loops`` does); padding edges (``edge_mask`` False) are dropped.

    Args:
        edge_index: ``[B, 2, E]`` node indices within each row.
        edge_mask: ``[B, E]`` which edge slots hold an edge.
        num_nodes: ``N``, the node slots per row.

    Returns:
        ``(target, source, weight, self_weight)``: for every *directed* edge
        ``source -> target`` (flat node ids ``b * N + i``, ``2 E'`` of them) its weight
        :math:`1/\sqrt{\hat d_s \hat d_t}`, and ``self_weight [B * N]`` :math:`= 1/\hat d_i`.

    Shapes:
        - **input:** ``[B, 2, E]``, ``[B, E]``
        - **output:** ``[2E']``, ``[2E']``, ``[2E']``, ``[B N]``
    """
    B = edge_index.shape[0]
    offset = (torch.arange(B, device=edge_index.device) * num_nodes)[:, None]
    u, v = edge_index[:, 0], edge_index[:, 1]
    keep = edge_mask & (u != v)
    u, v = (u + offset)[keep], (v + offset)[keep]
    count = torch.bincount(u, minlength=B * num_nodes) + torch.bincount(v, minlength=B * num_nodes)
    inv_sqrt = (count + 1).to(torch.float32).rsqrt()
    w = inv_sqrt[u] * inv_sqrt[v]
    return torch.cat([v, u]), torch.cat([u, v]), torch.cat([w, w]), inv_sqrt.square()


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


class GCNPolicyNet(nn.Module):
    r"""GCN policy network of the paper: logits over the nodes of padded map batches.

    Args:
        class_vectors: ``[C, d]`` word vector of every ontology class (row 0, the pose
            token, is zero); stored as a frozen buffer.
        gcn_channels: output sizes of the GCN layers (paper: ``[64]``).
        mlp_channels: hidden sizes of the MLP after the concatenation (paper: ``[64, 32]``;
            a last layer to 1 logit is always added).
        target_bias: add the GCN biases in the target embedding (paper: no).
        target_blind: zero the target embedding :math:`\mathbf{z}_{\mathrm{target}}`, so the
            logits cannot depend on the target (a control: what a policy earns from map
            structure alone, e.g. "poses with rich furniture"). Same weights as the normal net.

    Shapes:
        - **node_class:** ``[*, N]`` int64 class ids
        - **edge_index:** ``[*, 2, E]``; **edge_mask:** ``[*, E]``
        - **target:** ``[*]`` class id of the target
        - **action_mask:** ``[*, N]`` nodes whose logits are needed
        - **done:** ``[*, 1]`` or ``None``; rows already done are skipped
        - **output:** logits ``[*, N]`` (0 outside ``action_mask`` and on done rows)

    Example:
        >>> import torch
        >>> net = GCNPolicyNet(torch.randn(5, 8).index_fill(0, torch.tensor([0]), 0.0))
        >>> node_class = torch.tensor([[0, 0, 3, 4]])          # two poses, two landmarks
        >>> edge_index = torch.tensor([[[0, 2, 3], [1, 0, 1]]])  # pose chain, landmark edges
        >>> mask = torch.tensor([[True, True, False, False]])
        >>> net(node_class, edge_index, torch.ones(1, 3, dtype=torch.bool), torch.tensor([1]), mask).shape
        torch.Size([1, 4])
    """

    def __init__(
        self,
        class_vectors: Tensor,
        gcn_channels: Sequence[int] = (64,),
        mlp_channels: Sequence[int] = (64, 32),
        target_bias: bool = False,
        target_blind: bool = False,
    ):
        super().__init__()
        if class_vectors.ndim != 2:
            raise ConfigError("class_vectors", tuple(class_vectors.shape), "a [num_classes, dim] table")
        gcn_channels, mlp_channels = list(gcn_channels), list(mlp_channels)
        for name, chans, low in (("model.gcn_channels", gcn_channels, 1), ("model.mlp_channels", mlp_channels, 0)):
            if len(chans) < low or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in chans):
                raise ConfigError(name, chans, f"a list of {'at least one ' if low else ''}positive layer sizes",
                                  "the paper uses model.gcn_channels=[64] model.mlp_channels=[64,32]")
        self.register_buffer("class_vectors", class_vectors.detach().to(torch.float32).clone())
        self.gcn_channels, self.mlp_channels, self.target_bias = gcn_channels, mlp_channels, bool(target_bias)
        self.target_blind = bool(target_blind)
        dims = [class_vectors.shape[1], *gcn_channels]
        self.convs = nn.ModuleList(GCNLayer(a, b) for a, b in zip(dims[:-1], dims[1:]))
        dims = [2 * gcn_channels[-1], *mlp_channels, 1]
        self.mlp = nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))

    @property
    def num_classes(self) -> int:
        return self.class_vectors.shape[0]

    @property
    def embedding_dim(self) -> int:
        return self.class_vectors.shape[1]

    # ------------------------------------------------------------- GCN part
    #: compute the GCN embedding once per distinct map of a batch (see :meth:`embed`)
    dedup_layouts: bool = True

    def embed(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor | None = None,
              used: Tensor | None = None, dedup: bool | None = None) -> Tensor:
        r"""The GCN embeddings :math:`\mathbf{z}_i` (after the last ReLU).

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
        if rows is None:
            groups = layout_groups(node_class, edge_index, edge_mask) if (
                self.dedup_layouts if dedup is None else dedup) else None
            if groups is None:
                return self._embed(node_class, edge_index, edge_mask, None, None)
            first, inverse = groups
            maps = (node_class[first], edge_index[first], edge_mask[first])
            return self._embed(*maps, None, None).view(first.numel(), N, -1)[inverse]
        x, index = self.embed_unique(node_class, edge_index, edge_mask, rows, used, dedup)
        return x[index]

    def embed_unique(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor,
                     used: Tensor | None = None, dedup: bool | None = None) -> tuple[Tensor, Tensor]:
        """:meth:`embed` of ``rows`` as ``(x [R, F], index [len(rows)])`` with ``embed(...) == x[index]``.

        ``x`` holds each distinct (map, node) once, so per-node work after the GCN (the
        node half of the first MLP layer) can run on ``x`` before the gather.
        """
        groups = layout_groups(node_class, edge_index, edge_mask) if (
            self.dedup_layouts if dedup is None else dedup) else None
        return self._embed_grouped((node_class, edge_index, edge_mask), groups, rows, used)

    def _embed_grouped(self, maps: tuple[Tensor, Tensor, Tensor], groups: tuple[Tensor, Tensor] | None, rows: Tensor,
                       used: Tensor | None) -> tuple[Tensor, Tensor]:
        """:meth:`embed_unique` with the groups already known.

        ``groups``: ``(first, inverse)`` with ``maps[k][first]`` the distinct maps and
        ``inverse[b]`` the one of row ``b`` (``rows`` are ``b * N + i``); ``maps`` may hold
        more rows than the batch (only ``first`` is read). None: ``maps`` row ``b`` is row
        ``b``'s map, propagated on its own.
        """
        if groups is None:
            return self._embed(*maps, rows, used), torch.arange(rows.numel(), device=rows.device)
        N = maps[0].shape[1]
        first, inverse = groups
        U = first.numel()
        maps = tuple(t[first] for t in maps)
        shared = inverse[rows // N] * N + rows % N  # the same node in its map's representative
        need = torch.zeros(U * N, dtype=torch.bool, device=rows.device)
        need[shared if used is None else shared[used]] = True
        ids = need.nonzero().squeeze(-1)
        pos = torch.zeros(U * N, dtype=torch.long, device=rows.device).index_put_(
            (ids,), torch.arange(ids.numel(), device=rows.device))
        return self._embed(*maps, ids, None), pos[shared]

    def _embed(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor | None,
               used: Tensor | None) -> Tensor:
        """:meth:`embed` of every row on its own."""
        B, N = node_class.shape
        tgt, src, w, self_w = gcn_normalization(edge_index, edge_mask, N)
        cls = node_class.reshape(-1)
        last = len(self.convs) - 1
        x = None
        for k, conv in enumerate(self.convs):
            out_rows, out_used = (rows, used) if k == last else (None, None)
            if k == 0:  # node features are rows of the class table: aggregate per class, then multiply
                h = conv.lin(self.class_vectors)  # [C, F]
                x = self._propagate_table(h, cls, tgt, src, w, self_w, out_rows, out_used)
            else:
                x = self._propagate_edges(conv.lin(x), tgt, src, w, self_w, out_rows, out_used)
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
        C = h.shape[0]
        t, s, ww, sw, rows = self._select(tgt, src, w, self_w, rows, used, cls.numel())
        own = cls if rows is None else cls[rows]
        R = own.numel()
        weight = torch.zeros(R * C, dtype=h.dtype, device=h.device)
        weight.index_add_(0, t * C + cls[s], ww)
        weight.index_add_(0, torch.arange(R, device=h.device) * C + own, sw)
        return weight.view(R, C) @ h

    def _propagate_edges(self, x, tgt, src, w, self_w, rows, used):
        t, s, ww, sw, rows = self._select(tgt, src, w, self_w, rows, used, x.shape[0])
        own = x if rows is None else x[rows]
        return (own * sw[:, None]).index_add(0, t, x[s] * ww[:, None])

    def embed_target(self, target: Tensor) -> Tensor:
        r""":math:`\mathbf{z}_{\mathrm{target}}` ``[B, F]`` for target class ids ``[B]``."""
        z = self.class_vectors[target]
        for conv in self.convs:
            z = conv.lin(z)
            z = torch.relu(z + conv.bias if self.target_bias else z)
        return z

    # ------------------------------------------------------------- forward
    def forward(
        self,
        node_class: Tensor,
        edge_index: Tensor,
        edge_mask: Tensor,
        target: Tensor,
        action_mask: Tensor,
        done: Tensor | None = None,
    ) -> Tensor:
        batch_shape, N = node_class.shape[:-1], node_class.shape[-1]
        node_class = node_class.reshape(-1, N)
        edge_index = edge_index.reshape(-1, 2, edge_index.shape[-1])
        edge_mask = edge_mask.reshape(-1, edge_mask.shape[-1])
        target, action_mask = target.reshape(-1), action_mask.reshape(-1, N)
        if done is not None:
            active = ~done.reshape(-1)
            if not active.all():
                logits = torch.zeros(action_mask.shape, dtype=self.class_vectors.dtype, device=node_class.device)
                if active.any():
                    idx = active.nonzero().squeeze(-1)
                    part = self.forward(node_class[idx], edge_index[idx], edge_mask[idx], target[idx], action_mask[idx])
                    logits = logits.index_put((idx,), part)
                return logits.view(*batch_shape, N)
        groups = layout_groups(node_class, edge_index, edge_mask) if self.dedup_layouts else None
        return self._logits((node_class, edge_index, edge_mask), groups, target, action_mask).reshape(*batch_shape, N)

    def _logits(self, maps: tuple[Tensor, Tensor, Tensor], groups: tuple[Tensor, Tensor] | None, target: Tensor,
                action_mask: Tensor) -> Tensor:
        """Logits ``[B, N]`` of the rows of ``target [B]`` and ``action_mask [B, N]``; ``maps`` and ``groups`` as
        in :meth:`_embed_grouped` (found once per :meth:`forward`, handed down instead of searched again)."""
        B, N = action_mask.shape
        if groups is not None:
            # rows with the same map and target have the same logits: run each pair once, on the
            # union of its rows' masks, and give every row its pair's logits on its own mask
            pair, inverse = torch.unique(groups[1] * (self.num_classes + 1) + target, return_inverse=True)
            if pair.numel() < B:
                rep = torch.full((pair.numel(),), B, dtype=torch.long, device=target.device).scatter_reduce(
                    0, inverse, torch.arange(B, device=target.device), "amin")
                union = torch.zeros(pair.numel(), N, dtype=torch.int32, device=target.device).index_add_(
                    0, inverse, action_mask.to(torch.int32)) > 0
                part = self._logits(maps, (groups[0], groups[1][rep]), target[rep], union)
                return torch.where(action_mask, part[inverse], 0.0)
        # the nodes that need a logit, packed per row: slot k of row b is node idx[b, k]
        rank = action_mask.cumsum(1) - 1
        width = max(int(rank[:, -1].max()) + 1, 1)
        idx = torch.zeros(B, width + 1, dtype=torch.long, device=action_mask.device)
        idx.scatter_(1, torch.where(action_mask, rank, width), torch.arange(N, device=idx.device).expand(B, N))
        idx = idx[:, :width]  # unused slots point at node 0; their values are dropped
        used = torch.arange(width, device=idx.device) < (rank[:, -1:] + 1)
        rows = (idx + (torch.arange(B, device=idx.device) * N)[:, None]).reshape(-1)
        x, index = self._embed_grouped(maps, groups, rows, used.reshape(-1))
        zt = self.embed_target(target)  # [B, F]
        if self.target_blind:
            zt = torch.zeros_like(zt)
        first, F = self.mlp[0], x.shape[-1]
        # f1([z_i || z_t]) = W_node z_i + (W_target z_t + b): the node half once per distinct (map, node),
        # shared by the rows (targets) that need it, the target half once per row
        node_part, target_part = x @ first.weight[:, :F].T, (zt @ first.weight[:, F:].T + first.bias)[:, None]
        index = index.view(B, width)
        if B > 1 and torch.equal(index, index[:1].expand_as(index)):  # every row needs the same nodes: broadcast
            hid = node_part[index[0]][None] + target_part
        else:
            hid = node_part[index] + target_part
        rows_shape = hid.shape[:-1]
        hid = hid.reshape(-1, hid.shape[-1])
        # the layers on 2-d inputs, so each output is a fresh tensor and its ReLU runs in place (on the 3-d output
        # of a Linear, a view, the in-place ReLU costs the backward pass copies); the first ReLU is out of place
        # (hid is a view of the sum); the same logits and gradients bit for bit (checked with threads=1)
        for k, layer in enumerate(self.mlp[1:]):
            hid = layer(torch.relu(hid) if k == 0 else torch.relu_(hid))
        logits = torch.zeros(B, N + 1, dtype=hid.dtype, device=hid.device)  # column N collects unused slots
        return logits.scatter(1, torch.where(used, idx, N), hid.view(rows_shape))[:, :N]

    def extra_repr(self) -> str:
        blind = ", target_blind=True" if self.target_blind else ""
        return f"classes={self.num_classes}, dim={self.embedding_dim}, target_bias={self.target_bias}{blind}"

    @classmethod
    def from_config(cls, model_cfg: Mapping, class_vectors: Tensor) -> GCNPolicyNet:
        """Builds from a ``model`` config node (``conf/model/gcn.yaml``)."""
        name = model_cfg.get("name", "gcn")
        if name != "gcn":
            raise ConfigError("model.name", name, "'gcn' (the only network keys_rl ships)", "model=gcn")
        return cls(class_vectors, gcn_channels=list(model_cfg.get("gcn_channels", [64])),
                   mlp_channels=list(model_cfg.get("mlp_channels", [64, 32])),
                   target_bias=bool(model_cfg.get("target_bias", False)),
                   target_blind=bool(model_cfg.get("target_blind", False)))


class InverseCDFMaskedCategorical(MaskedCategorical):
    r"""``MaskedCategorical`` that draws a sample by inverse-CDF lookup: one uniform number per row.

    ``torch.multinomial`` (what ``Categorical.sample`` uses) spends several milliseconds on a
    ``[64, 1500]`` batch on CPU; a cumulative sum, one uniform :math:`u \sim U[0, 1)` per
    row and a binary search for the first :math:`i` with :math:`\mathrm{cdf}_i > u \cdot
    \mathrm{cdf}_N` draw from the same distribution (up to float rounding of the
    cumulative sum) about 25 times faster. Masked outcomes (probability 0) are never drawn:
    a zero-width interval cannot contain :math:`u`, and a draw that rounding pushes past
    the end is moved back to the row's last allowed outcome. Other sample shapes, sparse
    masks, ``log_prob``, ``entropy`` and ``mode`` are ``MaskedCategorical``'s.

    ``uniform`` (optional, a callable ``(rows, dtype, device) -> [rows, 1]``) replaces the
    global-RNG ``torch.rand``: training draws a wave's numbers at once with
    :class:`WaveUniforms` (with one generator per agent in a stack).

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


class WaveUniforms:
    """The sampler's uniform numbers, drawn per wave of episodes: ``steps`` numbers per row at the wave's first call.

    A training update plays one wave (every row from a reset, at most ``steps`` goals:
    the budget). Drawing the wave's numbers when it starts leaves the generators in a
    state that does not depend on how many steps the wave lasted, so

    * the collection loop needs no step-by-step knowledge of which rows still play to
      keep the random streams right (an accelerator is never waited for to know it:
      :func:`keys_rl.rollout.rollout_episodes`), and
    * an agent of a stack draws exactly the numbers of its single run, however long the
      other agents' episodes last.

    Step ``t`` of a wave gets row ``r``'s number ``u[t, r]`` of ``torch.rand(steps, rows, 1)``
    (per agent: ``generators[k]``'s draw for its ``rows`` rows); the same law as drawing per
    step. Calls before the first :meth:`new_wave` or past a wave's ``steps`` draw per call.

    Args:
        steps: numbers per row and wave (the env's budget).
        generators: None: the global RNG (one agent); else one ``torch.Generator`` per
            agent of a stack, each for ``rows`` consecutive rows.
        rows: rows per agent (with ``generators``).

    Example:
        >>> import torch
        >>> uniforms = WaveUniforms(steps=3)
        >>> _ = torch.manual_seed(0); uniforms.new_wave()
        >>> drawn = torch.stack([uniforms(2, torch.float32, "cpu") for _ in range(2)])  # a wave of 2 steps
        >>> _ = torch.manual_seed(0); torch.equal(drawn, torch.rand(3, 2, 1)[:2])
        True
    """

    def __init__(self, steps: int, generators: Sequence[torch.Generator] | None = None, rows: int | None = None):
        self.steps = int(steps)
        self.generators = None if generators is None else list(generators)
        self.rows = None if rows is None else int(rows)
        if self.generators is not None and self.rows is None:
            raise ValueError("WaveUniforms with one generator per agent needs rows (rows per agent).")
        self._block: Tensor | None = None
        self._next, self._starting = 0, False

    def new_wave(self) -> None:
        """The next call starts a wave: it draws all the wave's numbers."""
        self._starting, self._block = True, None

    def _draw(self, lead: tuple, n: int, dtype: torch.dtype, device) -> Tensor:
        if self.generators is None:
            return torch.rand(*lead, n, 1, dtype=dtype, device=device)
        if n != len(self.generators) * self.rows:
            raise ValueError(f"WaveUniforms of {len(self.generators)} agents x {self.rows} rows asked for {n} numbers.")
        return torch.cat([torch.rand(*lead, self.rows, 1, generator=g, dtype=dtype, device=device)
                          for g in self.generators], dim=-2)

    def __call__(self, n: int, dtype: torch.dtype, device) -> Tensor:
        if self._starting:
            self._block, self._next, self._starting = self._draw((self.steps,), n, dtype, device), 0, False
        if self._block is None or self._next >= self.steps:
            return self._draw((), n, dtype, device)
        if self._block.shape[1] != n:
            raise ValueError(f"WaveUniforms: this wave has {self._block.shape[1]} rows, a step asked for {n}; "
                             "call new_wave() before each wave of episodes.")
        self._next += 1
        return self._block[self._next - 1]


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
    """``(logits_key, mask_key)`` if ``actor``'s last module samples a ``cls`` (sub)class from exactly those, else None."""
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

    The distribution's own values up to float rounding, from fused ``softmax`` /
    ``log_softmax`` kernels: on CPU ``logsumexp`` (the distribution's normalisation) and
    ``exp`` of ``-inf`` entries are each several times slower. ``log=False`` skips the
    log-probabilities (``None``).
    """
    masked = logits.masked_fill(~mask, float("-inf"))
    return torch.softmax(masked, -1), (torch.log_softmax(masked, -1) if log else None)


def make_actor(net: nn.Module, *, in_keys: Sequence = POLICY_IN_KEYS, mask_key=K.ACTION_MASK,
               uniform: Callable | None = None) -> ProbabilisticActor:
    """Wraps a logits network as a TorchRL actor that samples allowed nodes.

    The network becomes ``TensorDictModule(net, in_keys, out_keys=["logits"])``; the
    actor draws ``action`` from ``MaskedCategorical(logits, mask=td[mask_key])`` (sampled by
    :class:`InverseCDFMaskedCategorical`) and
    writes its log-probability to ``action_log_prob``. It samples by default (the paper
    samples goals from the policy, also at evaluation); under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` it takes the mode.

    Args:
        net: a module mapping ``in_keys`` (positionally) to logits ``[*, N]``.
        in_keys: keys read by ``net`` (a missing one is passed as None).
        mask_key: the boolean key of allowed actions.
        uniform: the sampler's source of uniform numbers (default: the global torch RNG;
            see :class:`InverseCDFMaskedCategorical`).

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.world import class_vectors
        >>> env = SemanticMapEnv(batch_size=3, seed=0)
        >>> actor = make_actor(GCNPolicyNet(class_vectors(env.ontology.classes)))
        >>> env.rollout(10, actor, break_when_all_done=True)["action"].shape[0]
        3
    """
    module = TensorDictModule(net, in_keys=list(in_keys), out_keys=[K.LOGITS])
    return ProbabilisticActor(
        module,
        in_keys={"logits": K.LOGITS, "mask": mask_key},
        out_keys=[K.ACTION],
        distribution_class=InverseCDFMaskedCategorical,
        distribution_kwargs=None if uniform is None else {"uniform": uniform},
        return_log_prob=True,
        log_prob_key=K.SAMPLE_LOG_PROB,
        default_interaction_type=InteractionType.RANDOM,
    )


def build_actor(model_cfg: Mapping, vocab_cfg, ontology) -> ProbabilisticActor:
    """The actor of a run's config: class vectors of ``ontology`` from ``vocab_cfg``, net from ``model_cfg``.

    Example:
        >>> from keys_rl.world import Ontology
        >>> actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, Ontology.load("paper"))
        >>> sum(p.numel() for p in actor.parameters())
        13633
    """
    from keys_rl.world import class_vectors

    vectors = class_vectors(list(ontology.classes), vocab_cfg)
    return make_actor(GCNPolicyNet.from_config(model_cfg, vectors))


def policy_net(actor: nn.Module) -> GCNPolicyNet:
    """The :class:`GCNPolicyNet` inside an actor built by :func:`make_actor`."""
    for m in actor.modules():
        if isinstance(m, GCNPolicyNet):
            return m
    raise TypeError(f"no GCNPolicyNet inside {type(actor).__name__}")


_WAVES_BROKEN = ("EpisodeParamsCache(waves=True): a call after reset_cache() must start every row's episode "
                 "(step_count 0), and later calls must start none; call reset_cache() before each env.reset(), or "
                 "use waves=False for partial resets.")


class EpisodeParamsCache(TensorDictModuleBase):
    """Acts like ``actor`` but runs its network once per episode, reusing the logits at later steps.

    Valid for actors whose distribution parameters depend only on inputs that stay fixed
    during an episode — :class:`GCNPolicyNet` reads the map and the target, which the env
    never changes within an episode, and the shrinking ``action_mask`` only removes
    nodes. Each call recomputes the parameters of the rows that start an episode
    (``step_count == 0``) and samples every row from its cached parameters and its
    *current* mask, so the actions have exactly the plain actor's distribution. This is
    the collection-side twin of ``ReinforceLoss(episode_static=True)``.

    The cache is state: use one instance per env, call it on consecutive steps of that
    env (as :meth:`~torchrl.envs.EnvBase.rollout` does), and start with a reset.

    Args:
        actor: a probabilistic actor from :func:`make_actor`.
        step_key: the per-row step counter written by the env.
        waves: every call is either the first after :meth:`reset_cache` and starts every
            row's episode (a wave), or continues them (no row starts one); checked with
            ``torch._assert_async``, so the cache never reads the step counter on the host
            (no wait for an accelerator). Default False: any mix of fresh and continuing
            rows, found by host reads (as with a Collector's partial resets).
        keep_graph: compute the parameters of a wave of fresh episodes (every row at step
            0) with gradients, even under ``torch.no_grad()``, and keep them in
            :attr:`graph_params`; the rows still sample from detached copies. Handing them
            to :class:`~keys_rl.objectives.ReinforceLoss` (as the rollout's ``logits``)
            saves the loss its own forward pass: the same network on the same inputs, so
            the same values and gradients.

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.world import class_vectors
        >>> env = SemanticMapEnv(batch_size=4, seed=0)
        >>> actor = make_actor(GCNPolicyNet(class_vectors(env.ontology.classes)))
        >>> env.rollout(10, EpisodeParamsCache(actor), break_when_all_done=True)["action"].shape[0]
        4
    """

    def __init__(self, actor: ProbabilisticTensorDictSequential, step_key=K.STEP_COUNT, keep_graph: bool = False,
                 fast_sample: bool = True, waves: bool = False):
        super().__init__()
        self.actor, self.step_key, self.keep_graph = actor, step_key, bool(keep_graph)
        self.waves = bool(waves)
        self.fast_sample = bool(fast_sample)
        self.in_keys = list(dict.fromkeys([*actor.in_keys, step_key]))
        self.out_keys = list(actor.out_keys)
        self._params: TensorDictBase | None = None
        self._weights: tuple | None = None  # the fast sampler's (weights, their support, their width), see _sample
        self._sampler: tuple | bool | None = None  # (sampling module, (logits key, mask key)), or False: not ours
        #: with ``keep_graph``: the last wave's parameters, attached to the autograd graph
        self.graph_params: TensorDictBase | None = None

    def reset_cache(self) -> None:
        """Forgets the cached parameters (the next call must see only fresh episodes)."""
        self._params = None
        self._weights = None
        self.graph_params = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        fresh = tensordict.get(self.step_key).reshape(tensordict.shape) == 0
        cache = self._params
        if self.waves:
            wave = cache is None or cache.shape != tensordict.shape
            torch._assert_async(fresh.all() if wave else ~fresh.any(), _WAVES_BROKEN)
        else:
            all_fresh = bool(fresh.all())
            wave = cache is None or cache.shape != tensordict.shape or all_fresh
            if wave and not all_fresh:
                raise RuntimeError("EpisodeParamsCache was called mid-episode without cached parameters; "
                                   "start from env.reset() (or call reset_cache() and reset the env).")
        if wave:
            with torch.set_grad_enabled(self.keep_graph or torch.is_grad_enabled()):
                cache = self.actor.get_dist_params(tensordict.select(*self.actor.in_keys, strict=False).copy())
            cache = cache.exclude(*tensordict.keys(True, True))
            if self.keep_graph:
                self.graph_params = cache
                cache = cache.detach()
        elif not self.waves and fresh.any():
            self.graph_params = None  # only whole waves of fresh episodes are kept
            rows = fresh.nonzero().squeeze(-1)
            part = self.actor.get_dist_params(tensordict[rows].select(*self.actor.in_keys, strict=False))
            cache = cache.clone(False)
            for key in cache.keys(True, True):
                cache.set(key, cache.get(key).index_put((rows,), part.get(key)))
        if cache is not self._params:
            self._weights = None
        self._params = cache
        tensordict.update(cache)
        if self.fast_sample and self._sample(tensordict):
            return tensordict
        return self.actor[-1](tensordict)

    def _sample(self, tensordict: TensorDictBase) -> bool:
        """The actor's sampling step for :class:`InverseCDFMaskedCategorical`, without building the distribution.

        Writes what the actor's last module writes (``action`` and its log-probability),
        drawn from the same law: ``exp(logits - max)`` cached per episode times the current
        mask (the masked softmax up to float rounding; :func:`masked_probs` exactly for rows
        whose mask leaves the first one or whose weights underflow), the draw from
        :func:`inverse_cdf_sample`. Returns False (nothing done) for other distributions,
        sparse masks or non-random exploration.

        On CPU the per-step work covers only the columns up to the last one the episode's
        first mask allows in any row (the pose nodes, which come first: 1000 of the paper
        maps' 1500 slots): the cumulative sum of a prefix is that of the whole row there,
        so the draws are the same, for a third less work per step.
        """
        from tensordict.nn import interaction_type

        if self._sampler is None:  # the actor's sampling module and its keys, looked up once
            mod = self.actor[-1]
            keys = masked_categorical_keys(self.actor, InverseCDFMaskedCategorical)
            self._sampler = (mod, keys) if keys is not None and len(mod.out_keys) <= 2 else False
        if self._sampler is False:
            return False
        mod, keys = self._sampler
        if (interaction_type() or mod.default_interaction_type) != InteractionType.RANDOM:
            return False
        logits, mask = tensordict.get(keys[0]), tensordict.get(keys[1])
        if mask.dtype != torch.bool or mask.shape != logits.shape:
            return False
        shape, N = logits.shape[:-1], logits.shape[-1]
        logits, mask = logits.detach().reshape(-1, N), mask.reshape(-1, N)
        cheap = host_reads_are_cheap(mask)
        if self._weights is None or self._weights[1].shape != mask.shape:
            # once per episode: unnormalised probabilities exp(logits - max) on the first mask (their support),
            # kept up to the support's last column (on CPU: one host sync per episode)
            weights = masked_exp(logits, mask)[0]
            width = support_width(mask) if cheap else N
            self._weights = (weights[:, :width].contiguous() if width < N else weights, mask, width)
        weights, support, width = self._weights
        # each step: the weights on the current mask (float x uint8, see keys_rl.masks); the softmax's law up to
        # float rounding
        probs = weights * (mask[:, :width] if width < N else mask).view(torch.uint8)
        # the row totals are the cumulative sums' last column: the same for any width past the row's last node, so
        # a row's log-probability does not depend on the other rows (an agent of a stack = its single run)
        cdf = probs.cumsum(-1) if cheap else None
        # on CPU one check for the whole batch (a host sync), the rows only when it fails; on an accelerator every
        # step takes the (sync-free) row-wise path
        if cdf is None or bool(cdf[:, -1].amin() < UNDERFLOW) or bool(any_true(outside(mask, support))):
            # a mask outside the first one, or all its weights underflow: those rows get the exact softmax (every
            # column: a mask outside the support may allow columns past its width; the other rows have 0 there)
            total = probs.sum(-1, keepdim=True) if cdf is None else cdf[:, -1:]
            if width < N:
                probs = torch.nn.functional.pad(probs, (0, N - width))
            redo = (total < UNDERFLOW).squeeze(-1) | rows_any(outside(mask, support))
            probs = torch.where(redo[:, None], masked_probs(logits, mask, log=False)[0], probs)
            cdf = probs.cumsum(-1)
        total = cdf[:, -1:]
        action = _draw_from_cdf(cdf, (mod.distribution_kwargs or {}).get("uniform"))
        tensordict.set(mod.out_keys[0], action.reshape(shape))
        if mod.return_log_prob:
            log_prob = probs.gather(-1, action[:, None]).log() - total.log()
            tensordict.set(mod.log_prob_key, log_prob.reshape(shape))
        return True
