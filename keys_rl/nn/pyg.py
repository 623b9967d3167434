r"""Policy networks built from PyTorch Geometric layers: any of :data:`CONVS` in place of the paper's GCN layer.

:class:`PyGPolicyNet` is the paper's policy with the graph layer chosen in config
(``model=pyg``, ``conf/model/pyg.yaml``). With :math:`f_k` the ``k``-th PyG layer
(``model.conv``, ``model.layers`` of them, ``model.channels`` wide) and
:math:`\mathbf{Y}` the class word vectors of the nodes,

.. math::

    \mathbf{Z}^{(k)} = \mathrm{ReLU}\big(f_k(\mathbf{Z}^{(k-1)}, \mathcal{E})\big), \quad
    \mathbf{Z}^{(0)} = \mathbf{Y}, \qquad
    \mathbf{z}^{(k)}_{\mathrm{target}} = \mathrm{ReLU}\big(f_k(\mathbf{z}^{(k-1)}_{\mathrm{target}}, \varnothing)
        - f_k(\mathbf{0}, \varnothing)\big), \quad \mathbf{z}^{(0)}_{\mathrm{target}} = \mathbf{y}_{\mathrm{target}},

and the same MLP head as :class:`~keys_rl.nn.GCNPolicyNet` on
:math:`[\mathbf{z}_i \,\|\, \mathbf{z}_{\mathrm{target}}]` at every node.

**Target conditioning.** The paper embeds the target with the GCN layer's own weights,
:math:`\mathrm{ReLU}(\mathbf{y}_{\mathrm{target}}\boldsymbol{\Theta})`. A general layer has
no single :math:`\boldsymbol{\Theta}`, so the target passes through the same layers as a node
without neighbours, :math:`f_k(\mathbf{z}, \varnothing)`, minus the layer's response to a
zero node without neighbours, :math:`f_k(\mathbf{0}, \varnothing)` (its bias terms; the
paper's formula has no bias). For ``GCNConv``, :math:`f(\mathbf{z}, \varnothing) =
\mathbf{z}\boldsymbol{\Theta} + \mathbf{b}`, so this *is* the paper's target embedding; for
``GATConv`` and ``GATv2Conv`` likewise :math:`\mathbf{z}\boldsymbol{\Theta}`, for
``GraphConv`` and ``SAGEConv`` the root weight :math:`\mathbf{z}\mathbf{W}_{\mathrm{root}}`,
for ``TransformerConv`` the skip weight, for ``GINConv`` the centred MLP
:math:`h((1+\epsilon)\mathbf{z}) - h(\mathbf{0})`. ``target_bias=True`` keeps the bias
(:math:`f_k(\mathbf{z}, \varnothing)` alone: the target as an isolated graph node).

**Heterogeneous variant** (``model.hetero=true``): every layer is turned into one layer per
edge type of :data:`~keys_rl.world.maps.pyg.EDGE_TYPES` (pose–pose, pose → landmark,
landmark → pose) by ``torch_geometric.nn.to_hetero``, summed per destination node type, so
poses and landmarks get their own weights; the target is embedded as a landmark. It takes
the layers of :data:`HETERO_CONVS`: ``GCNConv`` takes no (source, destination) feature
pairs, and ``GATConv`` / ``GATv2Conv`` on pairs run without self-loops (PyG's rule), which
leaves a node without neighbours — the target — nothing but the bias.

``model=pyg model.conv=GCNConv`` with ``L`` layers of width ``c`` is
``model=gcn model.gcn_channels=[c, ..., c]``: the same parameters under the same names
(``load_state_dict`` works both ways) and the same logits (``tests/test_pyg.py``);
``model=gcn`` (:class:`~keys_rl.nn.FastGCNPolicyNet`) is the fast path of that special case.

**Speed.** Rows that hold the same map are propagated once (as one graph of
:func:`~keys_rl.nn.pyg_data.graph_tensors`), rows with the same map and target share their
logits, and the head runs only on the nodes ``action_mask`` allows (0 elsewhere and on rows
already ``done``; the distribution masks them). The logits depend only on the map and the
target, so :class:`~keys_rl.nn.EpisodeParamsCache` and ``ReinforceLoss(episode_static=True)``
apply. PyG's scatter does not run under ``torch.vmap``; a stack of agents
(:class:`~keys_rl.nn.StackedPolicyNet`) runs each network on its own rows instead.

Example:
    >>> import torch
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.nn import make_actor
    >>> from keys_rl.world import class_vectors
    >>> env = SemanticMapEnv(batch_size=2, seed=0)
    >>> net = PyGPolicyNet(class_vectors(env.ontology.classes), conv="GATConv", layers=2, heads=4)
    >>> td = make_actor(net)(env.reset())
    >>> td["logits"].shape, bool(td["action_mask"].gather(1, td["action"][:, None]).all())
    (torch.Size([2, 1500]), True)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
import torch_geometric.nn as pyg_nn
from torch import Tensor, nn
from torch.nn import functional as F

from keys_rl.conf import group_defaults
from keys_rl.errors import ConfigError, check_int
from keys_rl.store.jsonio import plain
from keys_rl.nn.gcn import ClassTablePolicy
from keys_rl.nn.pyg_data import graph_tensors, hetero_inputs
from keys_rl.nn.shared_maps import layout_groups
from keys_rl.world.maps.pyg import EDGE_TYPES, NODE_TYPES

__all__ = ["CONVS", "HETERO_CONVS", "PyGPolicyNet", "make_conv"]

#: the PyG layers ``model.conv`` may name (classes of ``torch_geometric.nn``)
CONVS = ("GCNConv", "GraphConv", "SAGEConv", "GATConv", "GATv2Conv", "GINConv", "TransformerConv")
_HEADED = ("GATConv", "GATv2Conv", "TransformerConv")  # model.heads applies
#: the layers ``model.hetero`` accepts: they take (source, destination) feature pairs and have a term for a node's
#: own features (GCNConv takes no pairs; GATConv / GATv2Conv on pairs must drop their self-loops, which leaves a node
#: without neighbours, such as the embedded target, nothing but the bias)
HETERO_CONVS = ("GraphConv", "SAGEConv", "GINConv", "TransformerConv")


def make_conv(name: str, in_channels: int, channels: int, heads: int = 1, kwargs: Mapping | None = None,
              bipartite: bool = False) -> nn.Module:
    """One PyG layer ``name`` mapping ``in_channels`` to ``channels`` features per node.

    ``GATConv``, ``GATv2Conv`` and ``TransformerConv`` get ``heads`` attention heads of
    ``channels // heads`` features each, concatenated (``channels`` per head averaged with
    ``kwargs={"concat": False}``); ``GINConv`` gets the MLP ``in -> channels -> channels``
    (ReLU between). ``bipartite``: the layer will see (source, destination) feature pairs
    (``to_hetero``; one of :data:`HETERO_CONVS`). ``kwargs`` go to the class
    (``model.conv_kwargs``, e.g. ``{"aggr": "max"}``).

    Raises:
        ConfigError: an unknown layer (naming :data:`CONVS`), a layer that cannot be
            heterogeneous, heads that do not apply or do not divide ``channels``, or keyword
            arguments the class refuses.

    Example:
        >>> make_conv("SAGEConv", 50, 64)
        SAGEConv(50, 64, aggr=mean)
        >>> make_conv("GATConv", 50, 64, heads=4)
        GATConv(50, 16, heads=4)
    """
    if name not in CONVS:
        raise ConfigError("model.conv", name, f"one of {', '.join(CONVS)} (a torch_geometric.nn layer)",
                          "e.g. model.conv=GATConv")
    if bipartite and name not in HETERO_CONVS:
        raise ConfigError("model.conv", name, f"with model.hetero=true one of {', '.join(HETERO_CONVS)} (layers "
                          "that take (source, destination) feature pairs and keep a node's own features)",
                          "model.conv=SAGEConv (or model.hetero=false)")
    kw = dict(kwargs or {})
    out = channels
    if name in _HEADED:
        kw.setdefault("heads", heads)
        if kw.get("concat", True):
            if channels % kw["heads"]:
                raise ConfigError("model.heads", kw["heads"], f"a divisor of model.channels={channels}",
                                  "e.g. model.heads=4 with model.channels=64")
            out = channels // kw["heads"]
    elif heads != 1:
        raise ConfigError("model.heads", heads, f"1: {name} has no attention heads (they apply to "
                          f"{', '.join(_HEADED)})", "model.heads=1")
    try:
        if name == "GINConv":
            mlp = nn.Sequential(nn.Linear(in_channels, channels), nn.ReLU(), nn.Linear(channels, channels))
            return pyg_nn.GINConv(mlp, **kw)
        return getattr(pyg_nn, name)(in_channels, out, **kw)
    except TypeError as err:
        raise ConfigError("model.conv_kwargs", kw, f"keyword arguments {name} accepts ({err})",
                          f"see the torch_geometric.nn.{name} documentation") from None


class _Layer(nn.Module):
    """One layer as a module of ``(x, edge_index)``, the form ``to_hetero`` transforms."""

    def __init__(self, conv: nn.Module):
        super().__init__()
        self.conv = conv

    def forward(self, x, edge_index):
        return self.conv(x, edge_index)


class PyGPolicyNet(ClassTablePolicy):
    r"""The paper's policy with PyG graph layers: logits over the nodes of padded map batches.

    Args:
        class_vectors: ``[C, d]`` word vector of every ontology class (row 0, the pose
            token, is zero); stored as a frozen buffer.
        conv: the layer, one of :data:`CONVS`.
        layers: number of graph layers.
        channels: output size of every graph layer.
        heads: attention heads (``GATConv``, ``GATv2Conv``, ``TransformerConv``; see :func:`make_conv`).
        hetero: one layer per edge type (``to_hetero`` over pose and landmark nodes).
        mlp_channels: hidden sizes of the head after the concatenation (a last layer to 1 logit is added).
        target_bias: keep the layers' bias terms in the target embedding (module docstring).
        target_blind: zero the target embedding (the target-blind control).
        conv_kwargs: more keyword arguments for every layer (e.g. ``{"aggr": "max"}``).

    Shapes:
        - **node_class:** ``[*, N]`` int64 class ids
        - **edge_index:** ``[*, 2, E]``; **edge_mask:** ``[*, E]``
        - **target:** ``[*]`` class id of the target
        - **action_mask:** ``[*, N]`` nodes whose logits are needed (``None``: all)
        - **done:** ``[*, 1]`` or ``None``; rows already done get no logits
        - **output:** logits ``[*, N]`` (0 outside ``action_mask`` and on done rows)

    Example:
        >>> import torch
        >>> net = PyGPolicyNet(torch.randn(5, 8).index_fill(0, torch.tensor([0]), 0.0), conv="SAGEConv", layers=2)
        >>> node_class = torch.tensor([[0, 0, 3, 4]])          # two poses, two landmarks
        >>> edge_index = torch.tensor([[[0, 2, 3], [1, 0, 1]]])  # pose chain, landmark edges
        >>> mask = torch.tensor([[True, True, False, False]])
        >>> logits = net(node_class, edge_index, torch.ones(1, 3, dtype=torch.bool), torch.tensor([1]), mask)
        >>> logits.shape, logits[0, 2:].tolist()
        (torch.Size([1, 4]), [0.0, 0.0])
    """

    def __init__(self, class_vectors: Tensor, conv: str = "GCNConv", layers: int = 1, channels: int = 64,
                 heads: int = 1, hetero: bool = False, mlp_channels: Sequence[int] = (64, 32),
                 target_bias: bool = False, target_blind: bool = False, conv_kwargs: Mapping | None = None):
        super().__init__()
        check_int(layers, "model.layers", fix="e.g. model.layers=2")
        check_int(channels, "model.channels", fix="e.g. model.channels=64")
        check_int(heads, "model.heads", fix="e.g. model.heads=4")
        mlp_channels = list(mlp_channels)
        if any(isinstance(c, bool) or not isinstance(c, int) or c < 1 for c in mlp_channels):
            raise ConfigError("model.mlp_channels", mlp_channels, "a list of positive layer sizes",
                              "the paper uses model.mlp_channels=[64,32]")
        self._set_class_table(class_vectors)
        self.conv, self.layers, self.channels, self.heads, self.hetero = conv, layers, channels, heads, bool(hetero)
        self.mlp_channels, self.target_bias, self.target_blind = mlp_channels, bool(target_bias), bool(target_blind)
        self.conv_kwargs = dict(plain(conv_kwargs) or {})
        dims = [class_vectors.shape[1], *[channels] * layers]
        convs = [make_conv(conv, a, b, heads, self.conv_kwargs, bipartite=self.hetero) for a, b in zip(dims, dims[1:])]
        if self.hetero:
            convs = [pyg_nn.to_hetero(_Layer(c), (list(NODE_TYPES), list(EDGE_TYPES)), aggr="sum") for c in convs]
        self.convs = nn.ModuleList(convs)
        self.mlp = self._mlp_head(channels, mlp_channels)

    def propagate(self, x: Tensor, edge_index: Tensor, node_type: Tensor) -> Tensor:
        r""":math:`\mathbf{Z}` ``[n, channels]`` of a PyG graph (:func:`~keys_rl.nn.pyg_data.graph_tensors`)."""
        if not self.hetero:
            for conv in self.convs:
                x = torch.relu(conv(x, edge_index))
            return x
        x_dict, edge_dict, nodes = hetero_inputs(x, edge_index, node_type)
        for conv in self.convs:
            x_dict = {k: torch.relu(v) for k, v in conv(x_dict, edge_dict).items()}
        out = x.new_zeros(x.shape[0], self.channels)
        for name, ids in zip(NODE_TYPES, nodes):
            out = out.index_put((ids,), x_dict[name])
        return out

    def embed(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, dedup: bool = True) -> Tensor:
        r"""The node embeddings :math:`\mathbf{Z}` ``[B, N, channels]`` of padded maps ``[B, N]``.

        ``dedup``: propagate rows holding the same map once (False: every row on its own,
        for maps already known to be distinct).
        """
        h, inverse = self._embed_distinct(node_class, edge_index, edge_mask, dedup)
        return h.view(-1, node_class.shape[1], h.shape[1])[inverse]

    def _embed_distinct(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, dedup: bool = True
                        ) -> tuple[Tensor, Tensor]:
        """``(h [U N, channels], inverse [B])``: the ``U`` distinct maps propagated once each; row ``b`` holds map
        ``inverse[b]``."""
        groups = layout_groups(node_class, edge_index, edge_mask) if dedup else None
        if groups is None:
            groups = (torch.arange(node_class.shape[0], device=node_class.device),) * 2
        first, inverse = groups
        maps = graph_tensors(node_class[first], edge_index[first], edge_mask[first], self.class_vectors)
        return self.propagate(*maps), inverse

    def _isolated(self, conv: nn.Module, x: Tensor) -> Tensor:
        """``conv``'s output on the nodes ``x`` without edges (as landmarks, in the heterogeneous variant)."""
        empty = torch.zeros(2, 0, dtype=torch.long, device=x.device)
        if not self.hetero:
            return conv(x, empty)
        return conv({"pose": x[:0], "landmark": x}, {t: empty for t in EDGE_TYPES})["landmark"]

    def embed_target(self, target: Tensor) -> Tensor:
        r""":math:`\mathbf{z}_{\mathrm{target}}` ``[B, channels]`` of target ids ``[B]`` (zeros if ``target_blind``)."""
        z = self.class_vectors[target]
        for conv in self.convs:
            out = self._isolated(conv, torch.cat([z, z.new_zeros(1, z.shape[1])]))  # the targets and a zero node
            z = torch.relu(out[:-1] if self.target_bias else out[:-1] - out[-1:])
        return torch.zeros_like(z) if self.target_blind else z

    def forward(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, target: Tensor,
                action_mask: Tensor | None = None, done: Tensor | None = None) -> Tensor:
        batch_shape, N = node_class.shape[:-1], node_class.shape[-1]
        nc, ei = node_class.reshape(-1, N), edge_index.reshape(-1, 2, edge_index.shape[-1])
        em, target = edge_mask.reshape(-1, edge_mask.shape[-1]), target.reshape(-1)
        C = self.num_classes
        mask = torch.ones_like(nc, dtype=torch.bool) if action_mask is None else action_mask.reshape(-1, N)
        if done is not None:
            mask = mask & ~done.reshape(-1, 1)
        h, inverse = self._embed_distinct(nc, ei, em)  # [U N, channels]: each distinct map once
        # rows with the same map and target have the same logits: the head runs once per distinct pair,
        # on the nodes that any of its rows allows
        pair, row_pair = torch.unique(inverse * C + target, return_inverse=True)
        union = torch.zeros(pair.numel(), N, dtype=torch.int32, device=nc.device).index_add_(
            0, row_pair, mask.to(torch.int32)) > 0
        p, i = union.nonzero(as_tuple=True)
        # f1([z_i || z_t]) = W_node z_i + (W_target z_t + b): the node half once per node of the distinct maps
        first_layer, Fz = self.mlp[0], h.shape[1]
        node_part = F.linear(h, first_layer.weight[:, :Fz])
        target_part = F.linear(self.embed_target(pair % C), first_layer.weight[:, Fz:], first_layer.bias)
        hid = node_part[(pair // C)[p] * N + i] + target_part[p]
        for layer in self.mlp[1:]:
            hid = layer(torch.relu(hid))
        logits = torch.zeros(pair.numel(), N, dtype=hid.dtype, device=hid.device).index_put((p, i), hid.squeeze(-1))
        return torch.where(mask, logits[row_pair], 0.0).view(*batch_shape, N)

    def extra_repr(self) -> str:
        return (f"classes={self.num_classes}, dim={self.embedding_dim}, conv={self.conv}, layers={self.layers}, "
                f"hetero={self.hetero}, target_bias={self.target_bias}"
                + (", target_blind=True" if self.target_blind else ""))

    @classmethod
    def from_config(cls, model_cfg: Mapping, class_vectors: Tensor) -> PyGPolicyNet:
        """Builds from a ``model`` config node (``conf/model/pyg.yaml``; fields it lacks come from that file)."""
        cfg = {**group_defaults("model", "pyg"), **plain(model_cfg)}
        if cfg["name"] != "pyg":
            raise ConfigError("model.name", cfg["name"], "'pyg' for PyGPolicyNet", "model=pyg")
        return cls(class_vectors, conv=cfg["conv"], layers=cfg["layers"], channels=cfg["channels"],
                   heads=cfg["heads"], hetero=bool(cfg["hetero"]), mlp_channels=list(cfg["mlp_channels"]),
                   target_bias=bool(cfg["target_bias"]), target_blind=bool(cfg["target_blind"]),
                   conv_kwargs=cfg["conv_kwargs"])
