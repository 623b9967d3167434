r"""Semantic maps as PyTorch Geometric graphs: :func:`to_pyg` and :func:`from_pyg`.

A :class:`~keys_rl.world.maps.SemanticMap` becomes a homogeneous
:class:`~torch_geometric.data.Data` (or, with ``hetero=True``, a
:class:`~torch_geometric.data.HeteroData` over the node types :data:`NODE_TYPES`), so a map
file can be handed to any PyG code; :func:`from_pyg` reads either back and validates it like
a file. Node order is the layout's: pose ``i`` is node ``i``, landmark ``j`` is node ``P + j``.

``Data`` attributes (``n = P + L`` nodes; every undirected edge stored in both directions,
first the map's edges as given, then their reverses, so ``data.is_undirected()``):

================  ==============  =========================================================
attribute         shape           meaning
================  ==============  =========================================================
``x``             [n, d] float    word vector of each node's class (pose nodes: the zero
                                  ``"<pose>"`` row), the policy's node features
``node_class``    [n] int64       row of ``classes``: 0 for poses
``node_type``     [n] int64       0 pose, 1 landmark (:data:`NODE_TYPES`)
``edge_index``    [2, 2E] int64   the ``E_p`` traversable and ``E_v`` visibility edges
``edge_type``     [2E] int64      :data:`EDGE_TYPES` index: 0 pose–pose, 1 pose → landmark,
                                  2 landmark → pose
``edge_length``   [2E] float64    metric maps only: pose–pose lengths (0 on visibility)
``pos``           [n, D] float64  only if some node has a position (NaN rows: none)
``node_id``       list of n       the file's ids
``room``          list of P       the poses' rooms (``None`` where absent)
``classes``       list of str     the map's class table (:attr:`SemanticMap.classes`)
================  ==============  =========================================================

plus ``num_ontology_classes``, ``name`` and ``meta``. ``HeteroData`` holds the same per
node type (``data["pose"]``, ``data["landmark"]``: ``x``, ``node_class``, ``node_id``,
``pos``; ``room`` on poses) and per edge type of :data:`EDGE_TYPES` (``edge_index`` in the
types' own node numbering; ``edge_length`` on pose–pose edges of metric maps).

Example:
    >>> from keys_rl.world import load_map
    >>> m = load_map("examples/apartment.json", "paper")
    >>> data = to_pyg(m)
    >>> data.num_nodes, data.x.shape[1], data.is_undirected(), int(data.node_type.sum())
    (52, 50, True, 20)
    >>> from_pyg(data, "paper").to_dict() == m.to_dict()
    True
    >>> hetero = to_pyg(m, hetero=True)
    >>> hetero["pose"].num_nodes, hetero["landmark", "seen_from", "pose"].edge_index.shape[1]
    (32, 54)
    >>> from_pyg(hetero, "paper").to_dict() == m.to_dict()
    True
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch_geometric.data import Data, HeteroData

from keys_rl.errors import KeysRLError
from keys_rl.world.class_table import class_vectors
from keys_rl.world.maps.format import FORMAT, VERSION
from keys_rl.world.maps.parse import parse_map
from keys_rl.world.maps.semantic_map import SemanticMap
from keys_rl.world.ontology import Ontology, as_ontology

__all__ = ["EDGE_TYPES", "NODE_TYPES", "from_pyg", "to_pyg"]

#: the node types, by ``node_type`` value
NODE_TYPES = ("pose", "landmark")
#: the directed edge types, by ``edge_type`` value: traversable pose–pose edges, and each visibility link both ways
EDGE_TYPES = (("pose", "path", "pose"), ("pose", "sees", "landmark"), ("landmark", "seen_from", "pose"))
_GRAPH_ATTRS = ("classes", "num_ontology_classes", "name", "meta")


def to_pyg(smap: SemanticMap, vocab=None, *, vectors: Tensor | None = None, hetero: bool = False) -> Data | HeteroData:
    """The map as a PyG graph (attributes: the module docstring).

    Args:
        smap: the map.
        vocab: the ``vocab`` config whose word vectors become ``x`` (default: the bundled table).
        vectors: a ``[C, d]`` class table to use instead (e.g. a policy's ``class_vectors``),
            one row per entry of ``smap.classes``.
        hetero: return a :class:`~torch_geometric.data.HeteroData` over :data:`NODE_TYPES`.
    """
    P, n = smap.num_poses, smap.num_nodes
    table = class_vectors(list(smap.classes), vocab) if vectors is None else vectors
    if table.shape[0] < len(smap.classes):
        raise KeysRLError(f"vectors has {table.shape[0]} rows but the map's class table {len(smap.classes)}; pass "
                          "one row per class of smap.classes (or vectors=None to look them up in vocab).")
    node_class = torch.zeros(n, dtype=torch.long)
    node_class[P:] = smap.landmark_class_ids
    Ep = smap.edges.shape[1]
    forward = torch.cat([smap.edges, torch.stack([smap.visibility[0] + P, smap.visibility[1]])], 1)
    kind = torch.cat([torch.zeros(Ep, dtype=torch.long), torch.full((smap.visibility.shape[1],), 2)])
    data = Data(x=table[node_class].to(torch.float32), node_class=node_class, node_type=(node_class != 0).long(),
                edge_index=torch.cat([forward, forward.flip(0)], 1), edge_type=torch.cat([kind, kind.clamp(max=1)]))
    if smap.edge_lengths is not None:
        length = torch.zeros(forward.shape[1], dtype=torch.float64)
        length[:Ep] = smap.edge_lengths
        data.edge_length = torch.cat([length, length])
    if smap.pose_positions is not None or smap.landmark_positions is not None:
        data.pos = torch.cat([_positions(smap.pose_positions, P, smap), _positions(smap.landmark_positions,
                                                                                     n - P, smap)])
    data.node_id, data.room = list(smap.node_ids), list(smap.pose_rooms)
    for key in _GRAPH_ATTRS:
        data[key] = list(smap.classes) if key == "classes" else getattr(smap, key)  # None or {}: not stored
    return _split(data) if hetero else data


def _positions(table: Tensor | None, count: int, smap: SemanticMap) -> Tensor:
    dim = next(t.shape[1] for t in (smap.pose_positions, smap.landmark_positions) if t is not None)
    return torch.full((count, dim), float("nan"), dtype=torch.float64) if table is None else table


def _split(data: Data) -> HeteroData:
    """The homogeneous :func:`to_pyg` graph as a :class:`HeteroData` over :data:`NODE_TYPES`."""
    out = HeteroData()
    P = int((data.node_type == 0).sum())
    ranges = {"pose": slice(0, P), "landmark": slice(P, data.num_nodes)}
    for name, rows in ranges.items():
        store = out[name]
        for key in ("x", "node_class", "pos"):
            if key in data:
                store[key] = data[key][rows]
        store.node_id = data.node_id[rows]
        store.num_nodes = rows.stop - rows.start
    out["pose"].room = list(data.room)
    for k, edge_type in enumerate(EDGE_TYPES):
        keep = data.edge_type == k
        src, dst = data.edge_index[:, keep]
        store = out[edge_type]
        store.edge_index = torch.stack([src - ranges[edge_type[0]].start, dst - ranges[edge_type[2]].start])
        if k == 0 and "edge_length" in data:
            store.edge_length = data.edge_length[keep]
    for key in _GRAPH_ATTRS:
        if key in data:
            setattr(out, key, data[key])
    return out


def _join(data: HeteroData) -> Data:
    """A :class:`HeteroData` over :data:`NODE_TYPES` as the homogeneous :func:`to_pyg` graph (poses first)."""
    missing = [t for t in NODE_TYPES if t not in data.node_types]
    if missing:
        raise KeysRLError(f"HeteroData has node types {data.node_types}; a keys_rl map needs {list(NODE_TYPES)} "
                          f"(missing {missing}).")
    pose, lm = data["pose"], data["landmark"]
    P, L = pose.num_nodes, lm.num_nodes
    offset = {"pose": 0, "landmark": P}
    edges, kinds, lengths = [], [], []
    for k, edge_type in enumerate(EDGE_TYPES):
        if edge_type in data.edge_types:
            ei = data[edge_type].edge_index
            edges.append(ei + torch.tensor([[offset[edge_type[0]]], [offset[edge_type[2]]]]))
            kinds.append(torch.full((ei.shape[1],), k))
            lengths.append(data[edge_type].get("edge_length", torch.zeros(ei.shape[1], dtype=torch.float64)))
    node_class = torch.cat([pose.get("node_class", torch.zeros(P, dtype=torch.long)), lm.node_class])
    out = Data(node_class=node_class, node_type=(torch.arange(P + L) >= P).long(), num_nodes=P + L,
               edge_index=torch.cat(edges, 1) if edges else torch.zeros(2, 0, dtype=torch.long),
               edge_type=torch.cat(kinds) if kinds else torch.zeros(0, dtype=torch.long))
    if EDGE_TYPES[0] in data.edge_types and "edge_length" in data[EDGE_TYPES[0]]:
        out.edge_length = torch.cat(lengths)
    if "pos" in pose or "pos" in lm:
        dim = (pose.pos if "pos" in pose else lm.pos).shape[1]
        out.pos = torch.cat([s.pos if "pos" in s else torch.full((s.num_nodes, dim), float("nan"), dtype=torch.float64)
                             for s in (pose, lm)])
    out.node_id = [*pose.get("node_id", range(P)), *lm.get("node_id", range(P, P + L))]
    out.room = pose.get("room", [None] * P)
    for key in _GRAPH_ATTRS:
        if key in data:
            out[key] = getattr(data, key)
    return out


def from_pyg(data: Data | HeteroData, ontology: Ontology | str = "paper", vocab=None, *,
             allow_extra_classes: bool = True) -> SemanticMap:
    """Reads a graph in :func:`to_pyg`'s layout back into a :class:`SemanticMap` (validated like a file).

    Needs ``node_class`` and ``classes`` (the class names), and ``node_type`` on a
    homogeneous graph; ``node_id``, ``room``, ``pos``, ``edge_length``, ``name`` and
    ``meta`` are read where present (ids default to the node index). Each undirected edge
    may be stored once or in both directions; ``x`` is not read (the map holds class names,
    the vectors come from the vocabulary).

    Args:
        data: a :class:`~torch_geometric.data.Data` or :class:`~torch_geometric.data.HeteroData`.
        ontology, vocab, allow_extra_classes: as for :func:`~keys_rl.world.load_map`.

    Raises:
        KeysRLError: an attribute it needs is missing; :class:`~keys_rl.world.MapFormatError`
            for anything that breaks the map format (e.g. a landmark–landmark edge).
    """
    if isinstance(data, HeteroData):
        data = _join(data)
    for key in ("node_class", "node_type", "classes"):
        if key not in data:
            raise KeysRLError(f"the PyG graph has no {key!r} attribute; from_pyg reads graphs laid out like "
                              "keys_rl.world.maps.pyg.to_pyg's (node_class, node_type, classes, edge_index).")
    kind, cls = data.node_type.tolist(), data.node_class.tolist()
    ids = list(data.node_id) if "node_id" in data else list(range(len(kind)))
    pos = data.pos.tolist() if "pos" in data else None
    rooms = iter(data.room if "room" in data else [])
    poses, landmarks = [], []
    for i, (t, c) in enumerate(zip(kind, cls)):
        rec = {"id": ids[i]}
        if pos is not None and not any(v != v for v in pos[i]):  # NaN: no position
            rec["position"] = pos[i]
        if t == 0:
            room = next(rooms, None)
            poses.append({**rec, **({"room": room} if room is not None else {})})
        else:
            landmarks.append({**rec, "class": data.classes[c]})
    out = {"format": FORMAT, "version": VERSION, "poses": poses, "landmarks": landmarks, **_edges(data, kind, ids)}
    for key in ("name", "meta"):
        if data.get(key):
            out[key] = data[key]
    return parse_map(out, as_ontology(ontology), vocab, allow_extra_classes=allow_extra_classes, source="PyG graph")


def _edges(data: Data, kind: list, ids: list) -> dict:
    """``edges`` and ``visibility`` records: every undirected pair once, in order of first appearance."""
    lengths = data.edge_length.tolist() if "edge_length" in data else None
    seen, edges, vis = set(), [], []
    for k, (u, v) in enumerate(data.edge_index.t().tolist()):
        if (v, u) in seen or (u, v) in seen:
            continue
        seen.add((u, v))
        if kind[u] == kind[v] == 0:
            edges.append({"source": ids[u], "target": ids[v], **({"length": lengths[k]} if lengths else {})})
        else:  # a landmark-landmark pair becomes a visibility record naming a landmark as pose: parse_map refuses it
            lm, pose = (u, v) if kind[u] else (v, u)
            vis.append({"landmark": ids[lm], "pose": ids[pose]})
    return {"edges": edges, "visibility": vis}
