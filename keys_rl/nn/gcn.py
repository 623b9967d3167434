r"""The paper's policy network in its reference form: Kipf GCN layers over word vectors, then an MLP per node.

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

This module is the plain form: :func:`gcn_norm`, :class:`GCNLayer` and
:class:`GCNPolicyNet`, each equation in one screen. Training and evaluation run
:class:`~keys_rl.nn.fast_gcn.FastGCNPolicyNet`, the same network with the same
parameters computed with shortcuts (maps shared between rows, the MLP only on allowed
nodes); ``tests/test_fast_gcn.py`` checks that both give the same logits and gradients,
``tests/test_gcn.py`` that :class:`GCNLayer` is PyG's ``GCNConv``.

Example:
    >>> import torch
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.nn import GCNPolicyNet, make_actor
    >>> from keys_rl.world import class_vectors
    >>> env = SemanticMapEnv(batch_size=2, seed=0)
    >>> actor = make_actor(GCNPolicyNet(class_vectors(env.ontology.classes)))
    >>> td = actor(env.reset())
    >>> td["logits"].shape, td["action"].shape, bool(td["action_mask"].gather(1, td["action"][:, None]).all())
    (torch.Size([2, 1500]), torch.Size([2]), True)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from torch import Tensor, nn

from keys_rl.conf import group_defaults
from keys_rl.envs.history import NUM_HISTORY_FEATURES
from keys_rl.errors import ConfigError
from keys_rl.nn.similarity import TargetSimilarity

__all__ = ["GCNLayer", "GCNPolicyNet", "gcn_norm", "gcn_propagate"]



def gcn_norm(edge_index: Tensor, edge_mask: Tensor, num_nodes: int, *, padded: bool = False
             ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    r"""Kipf's normalisation of a padded batch of undirected graphs, flattened into one graph.

    Row ``b``'s node ``i`` becomes node ``b * N + i``. Each stored edge ``(u, v)`` stands
    for both directions; self-loops given in ``edge_index`` are ignored (one self-loop per
    node is always added, as PyG's ``add_remaining_self_loops`` does); padding edges
    (``edge_mask`` False) are dropped, or with ``padded`` kept with weight 0.

    Args:
        edge_index: ``[B, 2, E]`` node indices within each row.
        edge_mask: ``[B, E]`` which edge slots hold an edge.
        num_nodes: ``N``, the node slots per row.
        padded: keep every edge slot (a padding slot or stored self-loop becomes an edge
            from its row's node 0 to itself with weight 0), so the output's shapes do not
            depend on the data: the form that works under ``torch.vmap``. Adding its zero
            terms leaves every propagated sum as it is.

    Returns:
        ``(target, source, weight, self_weight)``: for every *directed* edge
        ``source -> target`` (flat node ids, ``2 E'`` of them, ``2 B E`` with ``padded``)
        its weight :math:`1/\sqrt{\hat d_s \hat d_t}`, and ``self_weight [B * N]``
        :math:`= 1/\hat d_i`, with :math:`\hat d_i` the degree of node :math:`i` plus one
        (its self-loop).

    Shapes:
        - **input:** ``[B, 2, E]``, ``[B, E]``
        - **output:** ``[2E']``, ``[2E']``, ``[2E']``, ``[B N]``

    Example:
        >>> import torch
        >>> target, source, weight, self_weight = gcn_norm(torch.tensor([[[0], [1]]]), torch.tensor([[True]]), 3)
        >>> target.tolist(), source.tolist()  # the edge 0 - 1 in both directions; node 2 is isolated
        ([1, 0], [0, 1])
        >>> [round(w, 4) for w in weight.tolist()], [round(w, 4) for w in self_weight.tolist()]
        ([0.5, 0.5], [0.5, 0.5, 1.0])
        >>> w = gcn_norm(torch.tensor([[[0, 2], [1, 2]]]), torch.tensor([[True, True]]), 3, padded=True)[2]
        >>> [round(x, 4) for x in w.tolist()]  # the stored self-loop 2 - 2 kept, with weight 0
        [0.5, 0.0, 0.5, 0.0]
    """
    B = edge_index.shape[0]
    offset = (torch.arange(B, device=edge_index.device) * num_nodes)[:, None]
    u, v = edge_index[:, 0], edge_index[:, 1]
    keep = edge_mask & (u != v)
    if padded:
        u, v = (torch.where(keep, u, 0) + offset).reshape(-1), (torch.where(keep, v, 0) + offset).reshape(-1)
        ones = keep.reshape(-1).to(torch.long)
        count = torch.zeros(B * num_nodes, dtype=torch.long, device=u.device)
        count = count.index_add(0, u, ones).index_add(0, v, ones)
    else:
        u, v = (u + offset)[keep], (v + offset)[keep]
        count = torch.bincount(u, minlength=B * num_nodes) + torch.bincount(v, minlength=B * num_nodes)
    inv_sqrt = (count + 1).to(torch.float32).rsqrt()
    w = inv_sqrt[u] * inv_sqrt[v]
    if padded:
        w = torch.where(keep.reshape(-1), w, 0.0)
    return torch.cat([v, u]), torch.cat([u, v]), torch.cat([w, w]), inv_sqrt.square()


def gcn_propagate(h: Tensor, edge_index: Tensor, edge_mask: Tensor) -> Tensor:
    r""":math:`\hat{\mathbf{D}}^{-1/2}\hat{\mathbf{A}}\hat{\mathbf{D}}^{-1/2}\mathbf{H}` of node features ``h [B, N, F]``.

    The propagation of :class:`GCNLayer` without its weights (:func:`gcn_norm` with ``padded``, so it
    works under ``torch.vmap``).

    Example:
        >>> import torch
        >>> h = torch.tensor([[[1.0], [0.0], [4.0]]])  # nodes 0 - 1 joined, node 2 isolated
        >>> [round(x, 4) for x in gcn_propagate(h, torch.tensor([[[0], [1]]]), torch.tensor([[True]])).flatten().tolist()]
        [0.5, 0.5, 4.0]
    """
    B, N, F = h.shape
    target, source, weight, self_weight = gcn_norm(edge_index, edge_mask, N, padded=True)
    h = h.reshape(B * N, F)  # one row per flat node
    out = (h * self_weight[:, None]).index_add(0, target, h[source] * weight[:, None])  # sum over j of A_ij h_j
    return out.view(B, N, F)


class GCNLayer(nn.Module):
    r"""One Kipf graph convolution on a padded batch of undirected maps (PyG's ``GCNConv``).

    .. math::

        \mathbf{X}' = \hat{\mathbf{D}}^{-1/2}\hat{\mathbf{A}}\hat{\mathbf{D}}^{-1/2}
            \mathbf{X}\boldsymbol{\Theta} + \mathbf{b}

    with :math:`\hat{\mathbf{A}} = \mathbf{A} + \mathbf{I}` each row's adjacency with
    self-loops and :math:`\hat{D}_{ii} = \sum_j \hat{A}_{ij}` (:func:`gcn_norm`). Holds
    :math:`\boldsymbol{\Theta}` as ``lin.weight`` (``[out, in]``, Glorot-uniform
    initialised) and :math:`\mathbf{b}` as ``bias`` (zeros), named like ``GCNConv``'s, so
    ``GCNConv(d, 64).load_state_dict(layer.state_dict())`` works.

    Args:
        in_channels: input feature size.
        out_channels: output feature size.

    Shapes:
        - **input:** node features ``[B, N, in_channels]``, edge indices ``[B, 2, E]``
          (each edge once, both directions meant), edge mask ``[B, E]``
        - **output:** node features ``[B, N, out_channels]``

    Example:
        >>> import torch
        >>> layer = GCNLayer(3, 2)
        >>> x, edge_index = torch.randn(1, 4, 3), torch.tensor([[[0, 1, 2], [1, 2, 3]]])  # a path 0-1-2-3
        >>> layer(x, edge_index, torch.ones(1, 3, dtype=torch.bool)).shape
        torch.Size([1, 4, 2])
        >>> no_edges = torch.zeros(1, 3, dtype=torch.bool)  # every node isolated: the propagation is the identity
        >>> torch.allclose(layer(x, edge_index, no_edges), layer.lin(x) + layer.bias)
        True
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

    def forward(self, x: Tensor, edge_index: Tensor, edge_mask: Tensor) -> Tensor:
        return gcn_propagate(self.lin(x), edge_index, edge_mask) + self.bias  # A_n (X Theta) + b

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}"


class ClassTablePolicy(nn.Module):
    """What every policy network of keys_rl shares: the frozen ``[C, d]`` class table and the paper's MLP head.

    Subclasses call :meth:`_set_class_table` first and :meth:`_mlp_head` after their graph layers
    (the order in which parameters are created fixes a seeded initialisation).
    """

    def _set_class_table(self, class_vectors: Tensor) -> None:
        if class_vectors.ndim != 2:
            raise ConfigError("class_vectors", tuple(class_vectors.shape), "a [num_classes, dim] table")
        self.register_buffer("class_vectors", class_vectors.detach().to(torch.float32).clone())

    @staticmethod
    def _mlp_head(node_width: int, mlp_channels: Sequence[int]) -> nn.ModuleList:
        """Linear layers ``2 * node_width -> *mlp_channels -> 1`` over ``[z_i || z_target]``."""
        dims = [2 * node_width, *mlp_channels, 1]
        return nn.ModuleList(nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:]))

    @property
    def num_classes(self) -> int:
        return self.class_vectors.shape[0]

    @property
    def embedding_dim(self) -> int:
        return self.class_vectors.shape[1]


class GCNPolicyNet(ClassTablePolicy):
    r"""GCN policy network of the paper: logits over the nodes of padded map batches.

    :meth:`forward` is the paper's network written out (see the module docstring):
    every node embedded by the GCN layers, the target embedded by the same weights,
    the concatenation, the MLP at every node.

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
        history: the node features also hold the ``history [*, N, 3]`` observation
            (:class:`~keys_rl.envs.history.HistoryFeatures`: visited, checked, distance), concatenated
            to the word vectors, :math:`[\mathbf{Y} \,\|\, \mathbf{H}]`; the target's own features
            are zero there. The logits then change within an episode (the network runs every step).
        similarity: ``False`` (the paper) or ``"bilinear"``: also feed the MLP's first layer
            the target-landmark similarity feature :math:`\mathbf{W}_s \mathbf{s}_i`
            (:mod:`keys_rl.nn.similarity`), held by :attr:`target_similarity` (``None`` when off).
        similarity_rank: the rank :math:`r` of ``"bilinear"``.

    Shapes:
        - **node_class:** ``[*, N]`` int64 class ids
        - **edge_index:** ``[*, 2, E]``; **edge_mask:** ``[*, E]``
        - **target:** ``[*]`` class id of the target
        - **action_mask:** ``[*, N]`` the nodes that can be drawn (read by the fast form only)
        - **done:** ``[*, 1]`` or ``None`` (read by the fast form only)
        - **map_id:** ``[*]`` or ``None``: rows with one id hold one map (read by the fast form only)
        - **history:** ``[*, N, 3]`` float (``history=True`` only)
        - **output:** logits ``[*, N]`` of every node

    Example:
        >>> import torch
        >>> net = GCNPolicyNet(torch.randn(5, 8).index_fill(0, torch.tensor([0]), 0.0))
        >>> node_class = torch.tensor([[0, 0, 3, 4]])          # two poses, two landmarks
        >>> edge_index = torch.tensor([[[0, 2, 3], [1, 0, 1]]])  # pose chain, landmark edges
        >>> mask = torch.tensor([[True, True, False, False]])
        >>> net(node_class, edge_index, torch.ones(1, 3, dtype=torch.bool), torch.tensor([1]), mask).shape
        torch.Size([1, 4])
        >>> sorted(net.state_dict())[:4]
        ['class_vectors', 'convs.0.bias', 'convs.0.lin.weight', 'mlp.0.bias']
    """

    def __init__(
        self,
        class_vectors: Tensor,
        gcn_channels: Sequence[int] = (64,),
        mlp_channels: Sequence[int] = (64, 32),
        target_bias: bool = False,
        target_blind: bool = False,
        history: bool = False,
        similarity: str | bool = False,
        similarity_rank: int = 8,
    ):
        super().__init__()
        gcn_channels, mlp_channels = list(gcn_channels), list(mlp_channels)
        for name, chans, low in (("model.gcn_channels", gcn_channels, 1), ("model.mlp_channels", mlp_channels, 0)):
            if len(chans) < low or any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in chans):
                raise ConfigError(name, chans, f"a list of {'at least one ' if low else ''}positive layer sizes",
                                  "the paper uses model.gcn_channels=[64] model.mlp_channels=[64,32]")
        self._set_class_table(class_vectors)
        self.gcn_channels, self.mlp_channels, self.target_bias = gcn_channels, mlp_channels, bool(target_bias)
        self.target_blind, self.history = bool(target_blind), bool(history)
        dims = [class_vectors.shape[1] + (NUM_HISTORY_FEATURES if self.history else 0), *gcn_channels]
        self.convs = nn.ModuleList(GCNLayer(a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.mlp = self._mlp_head(gcn_channels[-1], mlp_channels)
        if similarity and self.history:
            raise ConfigError("model.similarity", similarity, "false with model.history=true (not implemented together)",
                              "drop one of model.similarity and model.history")
        self.target_similarity = (TargetSimilarity(str(similarity), class_vectors.shape[1], similarity_rank,
                                                   self.mlp[0].out_features) if similarity else None)

    def embed(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, history: Tensor | None = None
              ) -> Tensor:
        r"""The GCN embeddings :math:`\mathbf{Z}` ``[B, N, F]`` (after the last ReLU) of maps ``[B, N]``."""
        x = self.class_vectors[node_class]  # Y: the word vector of every node's class
        if self.history:
            x = torch.cat([x, self._checked_history(history, node_class.shape)], -1)  # [Y || H]
        for conv in self.convs:
            x = torch.relu(conv(x, edge_index, edge_mask))
        return x

    def embed_target(self, target: Tensor) -> Tensor:
        r""":math:`\mathbf{z}_{\mathrm{target}}` ``[B, F]`` for target class ids ``[B]`` (zeros if ``target_blind``)."""
        z = self.class_vectors[target]
        if self.history:  # the target has no history: zero columns
            z = torch.nn.functional.pad(z, (0, NUM_HISTORY_FEATURES))
        for conv in self.convs:
            z = conv.lin(z)
            z = torch.relu(z + conv.bias if self.target_bias else z)
        return torch.zeros_like(z) if self.target_blind else z

    def _checked_history(self, history: Tensor | None, shape) -> Tensor:
        """``history`` as ``[B, N, 3]`` for node classes of ``shape [B, N]``; a clear error when it is missing."""
        if history is None or history.shape[-1] != NUM_HISTORY_FEATURES:
            raise ConfigError("history", None if history is None else tuple(history.shape),
                              f"a [*, N, {NUM_HISTORY_FEATURES}] observation for a network built with model.history=true",
                              "build the env with env.history=true (keys_rl.envs.HistoryFeatures)")
        return history.reshape(*shape, NUM_HISTORY_FEATURES).to(self.class_vectors.dtype)

    def forward(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, target: Tensor,
                action_mask: Tensor | None = None, done: Tensor | None = None, map_id: Tensor | None = None,
                history: Tensor | None = None) -> Tensor:
        *batch, N = node_class.shape
        E = edge_mask.shape[-1]
        z = self.embed(node_class.reshape(-1, N), edge_index.reshape(-1, 2, E), edge_mask.reshape(-1, E),
                       None if history is None else history.reshape(-1, N, history.shape[-1]))
        z_target = self.embed_target(target.reshape(-1))[:, None].expand_as(z)
        h = self.mlp[0](torch.cat([z, z_target], -1))  # f1([z_i || z_target]) for every node: [B, N, H]
        if self.target_similarity is not None:  # + W_s s_i
            s = self.similarity_features(node_class.reshape(-1, N), edge_index.reshape(-1, 2, E),
                                         edge_mask.reshape(-1, E), target.reshape(-1))
            h = h + self.target_similarity.lin(s)
        for layer in self.mlp[1:]:
            h = layer(torch.relu(h))
        return h.view(*batch, N)

    def similarity_features(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, target: Tensor
                            ) -> Tensor:
        r"""The similarity feature :math:`\mathbf{s}_i` ``[B, N, k]`` of maps ``[B, N]`` and targets ``[B]``."""
        sim = self.target_similarity
        g = gcn_propagate(sim.node_table(self.class_vectors)[node_class], edge_index, edge_mask)  # A_n Y V
        return sim.combine(g, sim.target_vectors(self.class_vectors, target))

    def extra_repr(self) -> str:
        blind = ", target_blind=True" if self.target_blind else ""
        blind += ", history=True" if self.history else ""
        blind += f", similarity={self.target_similarity.mode}" if self.target_similarity is not None else ""
        return f"classes={self.num_classes}, dim={self.embedding_dim}, target_bias={self.target_bias}{blind}"

    @classmethod
    def from_config(cls, model_cfg: Mapping, class_vectors: Tensor, **form) -> GCNPolicyNet:
        """Builds from a ``model`` config node (``conf/model/gcn.yaml``; fields it lacks come from that file).

        ``form``: keyword arguments of how a subclass computes (``dedup_nodes`` of the fast form), given by
        :func:`keys_rl.nn.build_net` from the run's :class:`~keys_rl.compute.Compute`.
        """
        cfg = {**group_defaults("model", "gcn"), **model_cfg}
        if cfg["name"] != "gcn":
            raise ConfigError("model.name", cfg["name"], "'gcn' (the only network keys_rl ships)", "model=gcn")
        return cls(class_vectors, gcn_channels=list(cfg["gcn_channels"]), mlp_channels=list(cfg["mlp_channels"]),
                   target_bias=bool(cfg["target_bias"]), target_blind=bool(cfg["target_blind"]),
                   history=bool(cfg["history"]), similarity=cfg["similarity"] or False,
                   similarity_rank=cfg["similarity_rank"], **form)
