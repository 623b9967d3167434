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
    >>> from keys_rl.models import GCNPolicyNet, make_actor
    >>> from keys_rl.vocab import class_vectors
    >>> env = SemanticMapEnv(batch_size=2, seed=0)
    >>> net = GCNPolicyNet(class_vectors(env.ontology.classes))
    >>> actor = make_actor(net)
    >>> td = actor(env.reset())
    >>> td["logits"].shape, td["action"].shape, bool(td["action_mask"].gather(1, td["action"][:, None]).all())
    (torch.Size([2, 1500]), torch.Size([2]), True)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import InteractionType, ProbabilisticTensorDictSequential, TensorDictModule, TensorDictModuleBase
from torch import Tensor, nn
from torchrl.modules import MaskedCategorical, ProbabilisticActor

from keys_rl import keys as K
from keys_rl.errors import ConfigError

__all__ = ["EpisodeParamsCache", "GCNLayer", "GCNPolicyNet", "POLICY_IN_KEYS", "build_actor", "gcn_normalization",
           "make_actor", "policy_net"]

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


class GCNPolicyNet(nn.Module):
    r"""GCN policy network of the paper: logits over the nodes of padded map batches.

    Args:
        class_vectors: ``[C, d]`` word vector of every ontology class (row 0, the pose
            token, is zero); stored as a frozen buffer.
        gcn_channels: output sizes of the GCN layers (paper: ``[64]``).
        mlp_channels: hidden sizes of the MLP after the concatenation (paper: ``[64, 32]``;
            a last layer to 1 logit is always added).
        target_bias: add the GCN biases in the target embedding (paper: no).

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
    def embed(self, node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, rows: Tensor | None = None,
              used: Tensor | None = None) -> Tensor:
        r"""The GCN embeddings :math:`\mathbf{z}_i` (after the last ReLU).

        Args:
            node_class: ``[B, N]``; edge_index: ``[B, 2, E]``; edge_mask: ``[B, E]``.
            rows: flat node ids ``b * N + i`` to return (default: all ``B * N``).
            used: ``[len(rows)]`` bool, which entries of ``rows`` are wanted (default: all);
                the others are filler (their output is undefined) and may repeat ids.
                Wanted ids must be unique.

        Returns:
            ``[len(rows), F]`` (or ``[B, N, F]`` when ``rows`` is None).
        """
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
        # the nodes that need a logit, packed per row: slot k of row b is node idx[b, k]
        B = action_mask.shape[0]
        rank = action_mask.cumsum(1) - 1
        width = max(int(rank[:, -1].max()) + 1, 1)
        idx = torch.zeros(B, width + 1, dtype=torch.long, device=node_class.device)
        idx.scatter_(1, torch.where(action_mask, rank, width), torch.arange(N, device=idx.device).expand(B, N))
        idx = idx[:, :width]  # unused slots point at node 0; their values are dropped
        used = torch.arange(width, device=idx.device) < (rank[:, -1:] + 1)
        rows = (idx + (torch.arange(B, device=idx.device) * N)[:, None]).reshape(-1)
        z = self.embed(node_class, edge_index, edge_mask, rows, used.reshape(-1)).view(B, width, -1)
        zt = self.embed_target(target)  # [B, F]
        first, F = self.mlp[0], z.shape[-1]
        # f1([z_i || z_t]) = W_node z_i + (W_target z_t + b): the target half once per row
        hid = torch.baddbmm((zt @ first.weight[:, F:].T + first.bias)[:, None], z, first.weight[:, :F].T.expand(B, F, -1))
        for layer in self.mlp[1:]:
            hid = layer(torch.relu(hid))
        logits = torch.zeros(B, N + 1, dtype=hid.dtype, device=hid.device)  # column N collects unused slots
        logits = logits.scatter(1, torch.where(used, idx, N), hid.squeeze(-1))[:, :N]
        return logits.reshape(*batch_shape, N)

    def extra_repr(self) -> str:
        return f"classes={self.num_classes}, dim={self.embedding_dim}, target_bias={self.target_bias}"

    @classmethod
    def from_config(cls, model_cfg: Mapping, class_vectors: Tensor) -> GCNPolicyNet:
        """Builds from a ``model`` config node (``conf/model/gcn.yaml``)."""
        name = model_cfg.get("name", "gcn")
        if name != "gcn":
            raise ConfigError("model.name", name, "'gcn' (the only network keys_rl ships)", "model=gcn")
        return cls(class_vectors, gcn_channels=list(model_cfg.get("gcn_channels", [64])),
                   mlp_channels=list(model_cfg.get("mlp_channels", [64, 32])),
                   target_bias=bool(model_cfg.get("target_bias", False)))


def make_actor(net: nn.Module, *, in_keys: Sequence = POLICY_IN_KEYS, mask_key=K.ACTION_MASK) -> ProbabilisticActor:
    """Wraps a logits network as a TorchRL actor that samples allowed nodes.

    The network becomes ``TensorDictModule(net, in_keys, out_keys=["logits"])``; the
    actor draws ``action`` from ``MaskedCategorical(logits, mask=td[mask_key])`` and
    writes its log-probability to ``action_log_prob``. It samples by default (the paper
    samples goals from the policy, also at evaluation); under
    ``set_exploration_type(ExplorationType.DETERMINISTIC)`` it takes the mode.

    Args:
        net: a module mapping ``in_keys`` (positionally) to logits ``[*, N]``.
        in_keys: keys read by ``net`` (a missing one is passed as None).
        mask_key: the boolean key of allowed actions.

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.vocab import class_vectors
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
        distribution_class=MaskedCategorical,
        return_log_prob=True,
        log_prob_key=K.SAMPLE_LOG_PROB,
        default_interaction_type=InteractionType.RANDOM,
    )


def build_actor(model_cfg: Mapping, vocab_cfg, ontology) -> ProbabilisticActor:
    """The actor of a run's config: class vectors of ``ontology`` from ``vocab_cfg``, net from ``model_cfg``.

    Example:
        >>> from keys_rl.ontology import Ontology
        >>> actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, Ontology.load("paper"))
        >>> sum(p.numel() for p in actor.parameters())
        13633
    """
    from keys_rl.vocab import class_vectors

    vectors = class_vectors(list(ontology.classes), vocab_cfg)
    return make_actor(GCNPolicyNet.from_config(model_cfg, vectors))


def policy_net(actor: nn.Module) -> GCNPolicyNet:
    """The :class:`GCNPolicyNet` inside an actor built by :func:`make_actor`."""
    for m in actor.modules():
        if isinstance(m, GCNPolicyNet):
            return m
    raise TypeError(f"no GCNPolicyNet inside {type(actor).__name__}")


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

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.vocab import class_vectors
        >>> env = SemanticMapEnv(batch_size=4, seed=0)
        >>> actor = make_actor(GCNPolicyNet(class_vectors(env.ontology.classes)))
        >>> env.rollout(10, EpisodeParamsCache(actor), break_when_all_done=True)["action"].shape[0]
        4
    """

    def __init__(self, actor: ProbabilisticTensorDictSequential, step_key=K.STEP_COUNT):
        super().__init__()
        self.actor, self.step_key = actor, step_key
        self.in_keys = list(dict.fromkeys([*actor.in_keys, step_key]))
        self.out_keys = list(actor.out_keys)
        self._params: TensorDictBase | None = None

    def reset_cache(self) -> None:
        """Forgets the cached parameters (the next call must see only fresh episodes)."""
        self._params = None

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        fresh = tensordict.get(self.step_key).reshape(tensordict.shape) == 0
        cache = self._params
        if cache is None or cache.shape != tensordict.shape or fresh.all():
            if not fresh.all():
                raise RuntimeError("EpisodeParamsCache was called mid-episode without cached parameters; "
                                   "start from env.reset() (or call reset_cache() and reset the env).")
            cache = self.actor.get_dist_params(tensordict.select(*self.actor.in_keys, strict=False).copy())
            cache = cache.exclude(*tensordict.keys(True, True))
        elif fresh.any():
            rows = fresh.nonzero().squeeze(-1)
            part = self.actor.get_dist_params(tensordict[rows].select(*self.actor.in_keys, strict=False))
            cache = cache.clone(False)
            for key in cache.keys(True, True):
                cache.set(key, cache.get(key).index_put((rows,), part.get(key)))
        self._params = cache
        tensordict.update(cache)
        return self.actor[-1](tensordict)
