r"""The env's padded observations as PyTorch Geometric graphs, and per-node outputs back to the env's ``[B, N]`` layout.

Observations are dense, padded tensors (:mod:`keys_rl.keys`): ``node_class [B, N]``, a
padded undirected edge list ``edge_index [B, 2, E]`` with ``edge_mask [B, E]``, ``target [B]``,
``action_mask [B, N]``. PyG wants one disjoint graph per batch: node features ``x``, a
directed ``edge_index`` holding each undirected edge both ways, a ``batch`` vector.

* :func:`to_pyg_batch` converts an observation (or layout) TensorDict into a
  :class:`~torch_geometric.data.Batch` with one graph per row. Rows holding the very same
  map (:func:`~keys_rl.nn.shared_maps.layout_groups`: a fixed training layout repeats one map
  in every row) are converted once and share the result.
* :func:`to_dense_logits` scatters per-node outputs of such a batch back into ``[B, N]``,
  with ``fill`` on the slots that are masked or hold no node — what
  :func:`~keys_rl.nn.make_actor`'s masked categorical reads.
* :func:`graph_tensors` and :func:`hetero_inputs` are the tensor-level conversions behind
  them, used inside :class:`~keys_rl.nn.pyg.PyGPolicyNet` (which builds no Python objects
  per graph).

Node types and edge types are those of map files (:mod:`keys_rl.world.maps.pyg`): a node
is a pose if its class is the ``"<pose>"`` token 0, else a landmark.

Example:
    >>> import torch
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.world import class_vectors
    >>> env = SemanticMapEnv(batch_size=3, seed=0)
    >>> vectors = class_vectors(env.ontology.classes)
    >>> td = env.reset()
    >>> batch = to_pyg_batch(td, vectors)
    >>> batch.num_graphs, batch.x.shape[1], bool(batch.is_undirected())
    (3, 50, True)
    >>> int(batch.num_nodes) == int(td["node_mask"].sum())  # padding slots are no nodes
    True
    >>> batch.target.tolist() == td["target"].tolist(), batch.target_x.shape
    (True, torch.Size([3, 50]))
    >>> logits = to_dense_logits(batch.x.sum(-1), batch, td["action_mask"].shape[-1], fill=float("-inf"))
    >>> bool((logits.isfinite() == td["action_mask"]).all())      # finite exactly on the allowed slots
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torch_geometric.data import Batch, Data

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.nn.shared_maps import layout_groups
from keys_rl.world.maps.pyg import EDGE_TYPES, NODE_TYPES

__all__ = ["graph_tensors", "hetero_inputs", "to_dense_logits", "to_pyg_batch"]


def graph_tensors(node_class: Tensor, edge_index: Tensor, edge_mask: Tensor, class_vectors: Tensor
                  ) -> tuple[Tensor, Tensor, Tensor]:
    r"""Rows of a padded map batch as one disjoint graph, every node slot a node.

    Row ``b``'s slot ``i`` becomes node ``b * N + i``. Each stored edge ``(u, v)`` (an
    undirected edge) becomes the directed edges ``u -> v`` and ``v -> u``; padding edges
    (``edge_mask`` False) and self-loops are dropped — the normalisation of
    :func:`keys_rl.nn.gcn.gcn_norm`, so PyG's ``GCNConv`` (which adds one self-loop per
    node) computes :class:`~keys_rl.nn.GCNLayer`'s propagation. Padding slots become
    isolated nodes: no message-passing layer lets them change another node.

    Args:
        node_class: ``[B, N]`` class ids; edge_index: ``[B, 2, E]``; edge_mask: ``[B, E]``.
        class_vectors: ``[C, d]`` the class table (row 0, the pose token, is zero).

    Returns:
        ``(x [B N, d], edge_index [2, 2 E'], node_type [B N])`` with node type 0 for poses
        (class 0) and 1 for landmarks.

    Example:
        >>> import torch
        >>> x, ei, node_type = graph_tensors(torch.tensor([[0, 0, 3]]), torch.tensor([[[0, 2], [1, 0]]]),
        ...                                  torch.tensor([[True, True]]), torch.eye(4))
        >>> ei.tolist(), node_type.tolist()
        ([[0, 2, 1, 0], [1, 0, 0, 2]], [0, 0, 1])
    """
    B, N = node_class.shape
    offset = (torch.arange(B, device=edge_index.device) * N)[:, None]
    u, v = edge_index[:, 0], edge_index[:, 1]
    keep = edge_mask & (u != v)
    u, v = (u + offset)[keep], (v + offset)[keep]
    cls = node_class.reshape(-1)
    return class_vectors[cls], torch.stack([torch.cat([u, v]), torch.cat([v, u])]), (cls != 0).long()


def hetero_inputs(x: Tensor, edge_index: Tensor, node_type: Tensor) -> tuple[dict, dict, list[Tensor]]:
    """A homogeneous graph (:func:`graph_tensors`) as the dictionaries a ``to_hetero`` model takes.

    Returns:
        ``(x_dict, edge_index_dict, nodes)``: features per node type of
        :data:`~keys_rl.world.maps.pyg.NODE_TYPES`, edges per edge type of
        :data:`~keys_rl.world.maps.pyg.EDGE_TYPES` (in each type's own numbering), and
        ``nodes[t]`` the homogeneous ids of type ``t``'s nodes, so that
        ``out[nodes[t]] = out_dict[NODE_TYPES[t]]`` puts outputs back. Landmark–landmark
        edges (no keys_rl map has them) are dropped.

    Example:
        >>> import torch
        >>> x_dict, ei_dict, nodes = hetero_inputs(torch.eye(3), torch.tensor([[0, 2, 1, 0], [1, 0, 0, 2]]),
        ...                                        torch.tensor([0, 0, 1]))
        >>> ei_dict["landmark", "seen_from", "pose"].tolist(), [n.tolist() for n in nodes]
        ([[0], [0]], [[0, 1], [2]])
    """
    nodes = [(node_type == t).nonzero().squeeze(-1) for t in range(len(NODE_TYPES))]
    local = torch.empty_like(node_type)
    for ids in nodes:
        local[ids] = torch.arange(ids.numel(), device=ids.device)
    src_type, dst_type = node_type[edge_index[0]], node_type[edge_index[1]]
    index = {name: t for t, name in enumerate(NODE_TYPES)}
    edges = {}
    for edge_type in EDGE_TYPES:
        keep = (src_type == index[edge_type[0]]) & (dst_type == index[edge_type[2]])
        edges[edge_type] = local[edge_index[:, keep]]
    return {name: x[ids] for name, ids in zip(NODE_TYPES, nodes)}, edges, nodes


def to_pyg_batch(obs: TensorDictBase, class_vectors: Tensor) -> Batch:
    """An observation (or layout) TensorDict of batch size ``[B]`` as a PyG batch of ``B`` graphs.

    Graph ``b`` holds row ``b``'s nodes (the slots of ``node_mask``; every slot when the
    TensorDict has none) and its edges both ways (:func:`graph_tensors`). Node attributes:
    ``x [n, d]`` (class word vectors), ``node_class``, ``node_type`` (0 pose, 1 landmark),
    ``slot`` (the node's column in the ``[B, N]`` layout) and, if present,
    ``action_mask``. Graph attributes: ``target [B]`` and its word vector ``target_x [B, d]``
    if present. Rows holding the same map are converted once. Built with
    ``Batch.from_data_list``, so ``batch[b]`` and ``batch.to_data_list()`` work.

    Args:
        obs: a TensorDict with ``node_class``, ``edge_index``, ``edge_mask`` (optionally
            ``node_mask``, ``target``, ``action_mask``), batch size ``[B]``.
        class_vectors: ``[C, d]`` the class table.

    Raises:
        KeysRLError: an edge joins a slot that ``node_mask`` says holds no node.
    """
    if obs.batch_dims != 1:
        raise KeysRLError(f"to_pyg_batch converts a batch of size [B]; got {list(obs.batch_size)}. Fix: "
                          "obs.reshape(-1) (or obs.unsqueeze(0) for one map).")
    nc, ei, em = obs[K.NODE_CLASS], obs[K.EDGE_INDEX], obs[K.EDGE_MASK]
    node_mask = obs.get(K.NODE_MASK, torch.ones_like(nc, dtype=torch.bool))
    B, N = nc.shape
    groups = layout_groups(nc, ei, em)
    first, inverse = groups if groups is not None else (torch.arange(B), torch.arange(B))
    maps = [_map_graph(nc[r:r + 1], ei[r:r + 1], em[r:r + 1], node_mask[r], class_vectors, r)
            for r in first.tolist()]
    graphs = []
    for b, u in enumerate(inverse.tolist()):
        data = Data(**maps[u])
        if K.ACTION_MASK in obs.keys():
            data.action_mask = obs[K.ACTION_MASK][b][data.slot]
        if K.TARGET in obs.keys():
            data.target = obs[K.TARGET][b].reshape(1)
            data.target_x = class_vectors[data.target]
        graphs.append(data)
    return Batch.from_data_list(graphs)


def _map_graph(nc: Tensor, ei: Tensor, em: Tensor, node_mask: Tensor, class_vectors: Tensor, row: int) -> dict:
    """The attributes of one map's graph (nodes: the slots of ``node_mask``)."""
    x, edge_index, node_type = graph_tensors(nc, ei, em, class_vectors)
    slot = node_mask.nonzero().squeeze(-1)
    new = torch.full_like(node_type, -1).index_put_((slot,), torch.arange(slot.numel(), device=slot.device))
    edge_index = new[edge_index]
    if (edge_index < 0).any():
        raise KeysRLError(f"row {row}: an edge joins a slot that node_mask says holds no node. Fix: mark the slot "
                          "in node_mask, or drop the edge (edge_mask False).")
    return {"x": x[slot], "edge_index": edge_index, "node_class": nc[0][slot], "node_type": node_type[slot],
            "slot": slot, "num_nodes": slot.numel()}


def to_dense_logits(node_logits: Tensor, batch: Batch, num_slots: int, fill: float = 0.0) -> Tensor:
    """Per-node outputs of a :func:`to_pyg_batch` batch as the env's ``[B, N]`` layout.

    Args:
        node_logits: ``[n]`` one value per node of ``batch``.
        batch: the batch (its ``batch`` vector and ``slot``; ``action_mask`` if it has one).
        num_slots: ``N``, the node slots per row of the env.
        fill: the value of slots that hold no node or are not allowed by ``action_mask``
            (``0.0``: like :class:`~keys_rl.nn.FastGCNPolicyNet`, for a masked
            distribution; ``float("-inf")``: plain ``softmax``-ready logits).

    Returns:
        ``[B, N]`` with ``out[b, slot] = node_logits`` of row ``b``'s nodes.
    """
    rows, slots = batch.batch, batch.slot
    out = torch.full((batch.num_graphs, num_slots), fill, dtype=node_logits.dtype, device=node_logits.device)
    allowed = batch.action_mask if "action_mask" in batch else torch.ones_like(slots, dtype=torch.bool)
    return out.index_put((rows, slots), torch.where(allowed, node_logits, fill))
