"""Maps from other structures: a networkx graph (:func:`from_networkx`) or a generator layout (:func:`from_generated`).

Both build the ``keys_rl.map`` object and validate it like a file, so every map enters
keys_rl through the same checks. The reverse of :func:`from_networkx` is
:meth:`SemanticMap.to_networkx <keys_rl.world.SemanticMap.to_networkx>`, of
:func:`from_generated` :meth:`SemanticMap.to_layout <keys_rl.world.SemanticMap.to_layout>`.
"""

from __future__ import annotations

from collections.abc import Mapping

from tensordict import TensorDictBase

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.world.maps.format import FORMAT, VERSION, MapFormatError
from keys_rl.world.maps.parse import parse_map
from keys_rl.world.maps.semantic_map import SemanticMap, import_networkx
from keys_rl.world.ontology import Ontology, as_ontology

__all__ = ["from_generated", "from_networkx"]


def from_networkx(G, ontology: Ontology | str = "paper", vocab=None, *, allow_extra_classes: bool = True) -> SemanticMap:
    """Builds a :class:`SemanticMap` from a networkx graph (validated like a file).

    A node is a landmark if its ``kind`` attribute is ``"landmark"``, or, without
    ``kind``, if it has a ``class`` attribute; otherwise a pose. ``room``, ``class``,
    ``position`` (a sequence or array of 2 or 3 numbers) and the edge attribute
    ``length`` are read; other attributes are ignored. A pose–pose edge is traversable,
    a landmark–pose edge a visibility link; edge direction is ignored. ``G.graph["name"]``
    and ``G.graph["meta"]`` become the map's name and meta. Error messages index nodes
    and edges in ``G``'s iteration order.

    Args:
        G: a ``networkx`` graph (``Graph``, ``DiGraph``, ...).
        ontology, vocab, allow_extra_classes: as for :func:`~keys_rl.world.load_map`.

    Example:
        >>> from keys_rl.world import load_map
        >>> m = load_map("examples/apartment.json", "paper")
        >>> m2 = from_networkx(m.to_networkx(), "paper")
        >>> m2.num_poses == m.num_poses
        True
    """
    import_networkx()
    source = "networkx graph"
    kinds, poses, landmarks = {}, [], []
    for n, (node, attrs) in enumerate(G.nodes(data=True)):
        kind = attrs.get("kind", "landmark" if "class" in attrs else "pose")
        if kind not in ("pose", "landmark"):
            raise MapFormatError(source, f"node {n}", "'pose' or 'landmark'", id=node, field="kind", got=kind)
        kinds[node] = kind
        rec = {"id": node}
        for key in ("position", "room") + (("class",) if kind == "landmark" else ()):
            if attrs.get(key) is not None:
                rec[key] = attrs[key]
        (poses if kind == "pose" else landmarks).append(rec)
    edges, vis = [], []
    for u, v, attrs in G.edges(data=True):
        ku, kv = kinds[u], kinds[v]
        if ku == kv == "pose":
            edges.append({"source": u, "target": v, **({"length": attrs["length"]} if attrs.get("length") is not None else {})})
        elif ku == kv == "landmark":
            raise MapFormatError(source, f"edge ({u!r}, {v!r})", "a pose–pose or landmark–pose edge",
                                 got="landmark–landmark", hint="Landmarks connect only to the poses that see them.")
        else:
            vis.append({"landmark": u if ku == "landmark" else v, "pose": v if ku == "landmark" else u})
    landmarks = [{k: r[k] for k in r if k != "room"} for r in landmarks]
    data = {"format": FORMAT, "version": VERSION, "poses": poses, "landmarks": landmarks, "edges": edges, "visibility": vis}
    if G.graph.get("name"):
        data["name"] = G.graph["name"]
    if G.graph.get("meta"):
        data["meta"] = G.graph["meta"]
    return parse_map(data, as_ontology(ontology), vocab, allow_extra_classes=allow_extra_classes, source=source)


def from_generated(layout: TensorDictBase, ontology: Ontology | str = "paper", *, name: str | None = None,
                   meta: Mapping | None = None) -> SemanticMap:
    """Exports one generator map (:func:`keys_rl.world.generate_layouts`, :func:`~keys_rl.world.environment`).

    Node ids are the layout's node indices (integers); pose rooms come from the
    layout's ``room`` entry when present, edge lengths from ``edge_length`` (else hops).
    ``map.to_layout(world_capacity=cfg)`` gives back exactly the layout's tensors.

    Args:
        layout: one layout, batch size ``[]`` or ``[1]``.
        ontology: the ontology the layout was generated with.
        name: the map's name.
        meta: the map's free-form ``meta`` (e.g. the environment id and world config).

    Example:
        >>> import torch
        >>> from keys_rl.world import Ontology, WorldConfig, environment
        >>> layouts, _ = environment(0, WorldConfig(), Ontology.load("paper"))
        >>> m = from_generated(layouts, "paper")
        >>> torch.equal(m.to_layout(WorldConfig())["edge_index"], layouts["edge_index"])
        True
        >>> from_generated(layouts, "paper").num_poses
        1000
    """
    onto = as_ontology(ontology)
    if layout.batch_dims == 1 and layout.batch_size[0] == 1:
        layout = layout[0]
    elif layout.batch_dims != 0:
        raise KeysRLError(f"from_generated exports one map; got a layout batch of size {list(layout.batch_size)}. "
                          "Pass layouts[i] for map i.")
    cls = layout[K.NODE_CLASS].tolist()
    node_mask, pose_mask = layout[K.NODE_MASK].tolist(), layout[K.POSE_MASK].tolist()
    room = layout.get(K.ROOM).tolist() if K.ROOM in layout.keys() else None
    poses = [{"id": i, **({"room": onto.rooms[room[i]]} if room is not None else {})}
             for i, p in enumerate(pose_mask) if p]
    landmarks = [{"id": i, "class": onto.classes[cls[i]]} for i, (n, p) in enumerate(zip(node_mask, pose_mask)) if n and not p]
    lengths = layout.get(K.EDGE_LENGTH).tolist() if K.EDGE_LENGTH in layout.keys() else None
    edges, vis = [], []
    for k, ((a, b), m) in enumerate(zip(layout[K.EDGE_INDEX].t().tolist(), layout[K.EDGE_MASK].tolist())):
        if not m:
            continue
        if pose_mask[a] and pose_mask[b]:
            edges.append({"source": a, "target": b, **({"length": lengths[k]} if lengths is not None else {})})
        elif pose_mask[b] and node_mask[a]:
            vis.append({"landmark": a, "pose": b})
        elif pose_mask[a] and node_mask[b]:
            vis.append({"landmark": b, "pose": a})
        else:
            raise KeysRLError(f"layout edge slot {k} ({a}, {b}) joins two landmarks or an empty node slot.")
    data = {"format": FORMAT, "version": VERSION, "poses": poses, "landmarks": landmarks, "edges": edges, "visibility": vis}
    if name is not None:
        data["name"] = name
    if meta:
        data["meta"] = dict(meta)
    return parse_map(data, onto, False, allow_extra_classes=True, source="generated layout")
