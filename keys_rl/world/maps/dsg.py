"""Maps from a real SLAM system: Hydra / Kimera 3D scene graphs (``dsg.json``) through ``spark_dsg``.

MIT-SPARK's Hydra builds a layered 3D scene graph of a home while the robot explores: a
*places* layer (a graph of free-space positions the robot can move between), an *objects*
layer (segmented objects with a semantic label), a *rooms* layer, and more. The
``spark_dsg`` package (``pip install 'keys_rl[dsg]'``) reads and writes its files.
:func:`from_scene_graph` turns one into a ``keys_rl.map``:

=========================  ===========================================================
scene graph                keys_rl map
=========================  ===========================================================
place node (``PLACES``)    pose: id ``str(NodeSymbol)`` (``"p(12)"``), 3-D ``position``,
                           ``room`` = the name of its parent room node, if any
place–place edge           traversable edge (length: Euclidean distance of the positions)
object node (``OBJECTS``)  landmark: 3-D ``position``, ``class`` from its semantic label
                           through the label map (:func:`load_label_map`)
object–place edge          visibility link (either direction, any edge type)
room node (``ROOMS``)      only as the ``room`` of the places under it
=========================  ===========================================================

Hydra's places graph may fall apart into several pieces (``meta.place_components``);
queries and evaluation without path metrics work on any map, SPL and travel costs need one
piece (``eval.path=false`` otherwise). An object with *no* object–place edge (some exports keep only object–room edges, or none)
is made visible from every place within ``visibility_radius`` metres of it, or from its
nearest place when none is that close; the map's ``meta`` counts such objects. **Missing
positions** (read from the ``dsg.json`` itself, since spark_dsg fills in ``[0, 0, 0]``): a place
without one is an error (edge lengths and the radius need it); an object without one is kept,
without a position, when object–place edges say where it is seen from, and dropped otherwise;
``meta.objects_without_position`` counts both. A semantic label outside 0 to 2**32 - 1 is an
error (spark_dsg would wrap it). Not carried
over: the mesh, bounding boxes, colours and semantic features, object–object and
object–room edges, edge weights (lengths come from the positions), the agent trajectory
(``AGENTS``), buildings, 2-D places and layer partitions, and every attribute not named above.

**Labels.** An object's label is the name the scene graph's labelspace for the objects
layer gives its ``semantic_label``, else the integer label itself. The label map
(:mod:`keys_rl.world.maps.labels`) maps labels to classes: a label space of Hydra by name
(``labels="uhumans2_apartment"``, ``--labels mpcat40``: its ids and names, each name mapped to
the ontology's classes), a name table (``conf/labels/hydra.yaml``), or a path. Without one the
label space that the file's metadata names (``label_space``) is used, else the ``hydra`` name
table; an integer label that neither the file nor the map names is an error that lists the
shipped label spaces. A class may be an ontology class, any other word (an extra class) or
``null`` (the object is dropped); a label the map does not list is kept as a landmark class of
its own name. The result is validated by the map parser like a file, so a kept label without
a word vector is an error that names it.

Example:
    >>> import numpy as np, spark_dsg as dsg
    >>> G = dsg.DynamicSceneGraph()
    >>> for i in range(3):
    ...     attrs = dsg.PlaceNodeAttributes(); attrs.position = np.array([float(i), 0.0, 0.0])
    ...     _ = G.add_node(dsg.DsgLayers.PLACES, dsg.NodeSymbol("p", i), attrs)
    >>> _ = G.insert_edge(dsg.NodeSymbol("p", 0), dsg.NodeSymbol("p", 1))
    >>> _ = G.insert_edge(dsg.NodeSymbol("p", 1), dsg.NodeSymbol("p", 2))
    >>> obj = dsg.ObjectNodeAttributes(); obj.position = np.array([2.0, 0.5, 0.8]); obj.semantic_label = 7
    >>> _ = G.add_node(dsg.DsgLayers.OBJECTS, dsg.NodeSymbol("O", 0), obj)
    >>> G.set_labelspace(dsg.Labelspace({7: "refrigerator"}), dsg.DsgLayers.OBJECTS)
    >>> m = from_scene_graph(G, "paper", visibility_radius=1.0)  # no object-place edge: places within 1 m
    >>> m.pose_ids, m.landmark_classes, m.visibility.tolist()
    (('p(0)', 'p(1)', 'p(2)'), ('fridge',), [[0], [2]])
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path

from keys_rl.errors import KeysRLError
from keys_rl.world.maps.format import FORMAT, VERSION
from keys_rl.world.maps.labels import LABELS_DIR, LabelMap, label_key, label_spaces, load_label_map
from keys_rl.world.maps.parse import parse_map
from keys_rl.world.maps.semantic_map import SemanticMap
from keys_rl.world.ontology import Ontology, as_ontology

__all__ = ["LABELS_DIR", "LabelMap", "from_scene_graph", "import_spark_dsg", "load_label_map", "scene_graph_data"]

def import_spark_dsg():
    """The ``spark_dsg`` module, or a :class:`KeysRLError` that says how to install it."""
    try:
        import spark_dsg  # optional extra: pip install 'keys_rl[dsg]'
    except ImportError as err:
        raise KeysRLError(f"reading 3D scene graphs needs the spark-dsg package ({err}). Fix: "
                          "pip install 'keys_rl[dsg]' (or pip install spark-dsg).") from None
    return spark_dsg


def _load_graph(scene):
    dsg = import_spark_dsg()
    if isinstance(scene, dsg.DynamicSceneGraph):
        return dsg, scene, "scene graph"
    path = Path(scene)
    if not path.is_file():
        raise KeysRLError(f"scene graph {str(path)!r} does not exist. Fix: pass the dsg.json that Hydra wrote.")
    try:
        return dsg, dsg.DynamicSceneGraph.load(str(path)), str(path)
    except Exception as err:  # noqa: BLE001 - any reader failure is a bad file for the user
        raise KeysRLError(f"{str(path)!r} could not be read as a spark_dsg scene graph ({err}). Fix: pass a "
                          "dsg.json / .sparkdsg file written by Hydra or spark_dsg.") from None


def _layer(G, name: str, source: str):
    if not G.has_layer(name):
        raise KeysRLError(f"scene graph {source!r} has no layer {name!r} (layers: {sorted(G.layer_names)}). "
                          "Fix: name the layer that holds the places (places_layer=..., --places-layer).")
    return G.get_layer(name)


def _label_names(G, name: str) -> dict:
    try:
        return dict(G.get_labelspace(name).labels_to_names)
    except Exception:  # noqa: BLE001 - no labelspace stored for this layer
        return {}


def _position(node) -> list[float]:
    return [float(x) for x in node.attributes.position.reshape(-1)]


#: the range of a scene graph's semantic labels (spark_dsg stores them as uint32 and wraps others silently)
MAX_LABEL = 2**32 - 1


def file_attributes(path) -> dict:
    """``{node id value: the attributes object as written}`` of a JSON scene-graph file, ``{}`` for other files.

    spark_dsg fills what a file leaves out (a missing ``position`` becomes ``[0, 0, 0]``) and wraps a
    label outside uint32 (``-5`` -> ``4294967291``); the file itself says what was really given.
    """
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (ValueError, OSError):  # not JSON (a binary .sparkdsg): spark_dsg's reading is all there is
        return {}
    nodes = data.get("nodes") if isinstance(data, Mapping) else None
    return {n["id"]: n.get("attributes") for n in nodes or [] if isinstance(n, Mapping) and isinstance(n.get("id"), int)}


def _check_file_node(raw: dict, node, source: str, kind: str) -> bool:
    """Whether the file gives ``node`` a position; a label outside [0, :data:`MAX_LABEL`] is an error naming it."""
    attrs = raw.get(node.id.value)
    if attrs is None:  # not a JSON file (or a node it does not list): trust spark_dsg
        return True
    label = attrs.get("semantic_label") if isinstance(attrs, Mapping) else None
    if label is not None and not (isinstance(label, int) and 0 <= label <= MAX_LABEL):
        raise KeysRLError(f"{kind} {node.id} of {source!r} has semantic label {label!r}, outside the labels a scene "
                          f"graph can hold (integers 0 to 2**32 - 1; spark_dsg would read it as "
                          f"{node.attributes.semantic_label}). Fix: give it its label id from the labelspace.")
    pos = attrs.get("position") if isinstance(attrs, Mapping) else None
    return isinstance(pos, (list, tuple)) and len(pos) > 0


def _components(nodes: list, edges) -> int:
    """Number of connected components of the places graph (path metrics need one)."""
    root = {n: n for n in nodes}

    def find(n):
        while root[n] != n:
            root[n] = root[root[n]]
            n = root[n]
        return n

    for e in edges:
        root[find(e.source)] = find(e.target)
    return len({find(n) for n in nodes})


def _label_map(G, labels, ontology: str | None) -> LabelMap:
    """The label map of a conversion: ``labels``, or (None) the label space the file's metadata names
    (``label_space``), else the ``hydra`` name table."""
    if labels is None:
        named = (G.metadata.get() or {}).get("label_space")
        labels = named if isinstance(named, str) and named in label_spaces() else "hydra"
    return load_label_map(labels, ontology)


def _unnamed_label(node, label: int, source: str, lm_map: LabelMap) -> KeysRLError:
    return KeysRLError(
        f"object {node.id} of {source!r} has semantic label {label}, which the scene graph's labelspace does not "
        f"name and label map {lm_map.source!r} does not list. Fix: name the label space the segmenter used "
        f"(--labels NAME, labels=NAME; shipped: {', '.join(label_spaces())}), or add `{label}: <class>` "
        f"(or `{label}: null` to drop it) to a label map's classes (--labels PATH).")


def _objects(dsg, G, objects_layer: str, names: dict, lm_map: LabelMap, pos: dict, radius: float, source: str,
             raw: dict):
    """``(landmarks, visibility, meta entries)`` of the objects layer (module docstring); ``raw``: the file's own
    node attributes (an object without a position there is kept only where its object-place edges place it)."""
    landmarks, vis, dropped, kept, derived, unplaced = [], [], {}, set(), 0, [0, 0]
    objects = list(G.get_layer(objects_layer).nodes) if G.has_layer(objects_layer) else []
    for node in objects:
        placed = _check_file_node(raw, node, source, "object")
        label = names.get(node.attributes.semantic_label, node.attributes.semantic_label)
        if isinstance(label, int) and not lm_map.knows(label):
            raise _unnamed_label(node, label, source, lm_map)
        cls = lm_map.object_class(label)
        if isinstance(label, int) and label in lm_map.names:
            label = lm_map.names[label]
        if cls is None:
            dropped[str(label)] = dropped.get(str(label), 0) + 1
            continue
        if label_key(label) not in lm_map.classes:
            kept.add(cls)
        oid, p = str(node.id), _position(node)
        seen = sorted({s for s in (*node.parents(), *node.children(), *node.siblings()) if s in pos})
        if not placed:  # no position: kept only where its object-place edges place it
            unplaced[bool(seen)] += 1
            if not seen:
                continue
            p = None
        landmarks.append({"id": oid, "class": cls, **({"position": p} if p is not None else {})})
        if not seen:
            derived += 1
            dist = {s: math.dist(p, q) for s, q in pos.items()}
            seen = [s for s, d in dist.items() if d <= radius] or [min(dist, key=dist.get)]
        vis += [{"landmark": oid, "pose": str(dsg.NodeSymbol(s))} for s in seen]
    return landmarks, vis, {"objects_without_place_edges": derived,
                            "objects_without_position": {"kept": unplaced[1], "dropped": unplaced[0]},
                            "labels_kept_unmapped": sorted(kept), "labels_dropped": dict(sorted(dropped.items()))}


def scene_graph_data(scene, labels=None, *, places_layer: str = "PLACES", objects_layer: str = "OBJECTS",
                     rooms_layer: str = "ROOMS", visibility_radius: float = 2.0, ontology: str | None = None) -> dict:
    """The ``keys_rl.map`` mapping of a scene graph (the module docstring says what is carried over).

    Args:
        scene: a ``spark_dsg.DynamicSceneGraph`` or the path of a file it can load.
        labels: the label map (:func:`~keys_rl.world.maps.labels.load_label_map`: a label space such as
            ``"uhumans2_apartment"``, a name table such as ``"hydra"``, a path or a mapping); None: the
            label space the file's metadata names (``label_space``), else ``"hydra"``.
        places_layer, objects_layer, rooms_layer: the layer names to read.
        visibility_radius: metres; objects without an object–place edge are seen from the
            places this close (else from their nearest place).
        ontology: the ontology's name, which picks a label space's table (default ``"paper"``).

    Returns:
        The map as a mapping (not yet validated: :func:`from_scene_graph` validates it).
    """
    if not isinstance(visibility_radius, (int, float)) or isinstance(visibility_radius, bool) \
            or not visibility_radius >= 0 or math.isinf(visibility_radius):
        raise KeysRLError(f"visibility_radius {visibility_radius!r} is invalid: expected metres >= 0, e.g. 2.0.")
    if labels is not None:
        load_label_map(labels, ontology)  # a bad label map fails before the file is read
    dsg, G, source = _load_graph(scene)
    lm_map = _label_map(G, labels, ontology)
    places = _layer(G, places_layer, source)
    if places.num_nodes() == 0:
        raise KeysRLError(f"scene graph {source!r} has no nodes in layer {places_layer!r}, so the map would have no "
                          "poses. Fix: name the layer that holds the places (places_layer=..., --places-layer).")
    room_names = _label_names(G, rooms_layer)
    rooms = {n.id.value: n for n in G.get_layer(rooms_layer).nodes} if G.has_layer(rooms_layer) else {}
    raw = file_attributes(source) if source != "scene graph" else {}
    poses, pos = [], {}
    for node in places.nodes:
        if not _check_file_node(raw, node, source, "place"):
            missing = sum(not _check_file_node(raw, n, source, "place") for n in places.nodes)
            raise KeysRLError(f"place {node.id} of {source!r} has no position ({missing} of the {places.num_nodes()} "
                              "places have none): a pose needs one, for its edges' lengths and for the objects seen "
                              "from it (spark_dsg would put it at [0, 0, 0]). Fix: export the scene graph with the "
                              "places' positions, or remove those places.")
        rec = {"id": str(node.id), "position": _position(node)}
        parent = node.get_parent()
        if parent is not None and parent in rooms:
            room = rooms[parent].attributes
            rec["room"] = lm_map.room(room_names.get(room.semantic_label) or room.name or str(rooms[parent].id))
        poses.append(rec)
        pos[node.id.value] = rec["position"]
    edges = [{"source": str(dsg.NodeSymbol(e.source)), "target": str(dsg.NodeSymbol(e.target))} for e in places.edges]
    landmarks, vis, counts = _objects(dsg, G, objects_layer, _label_names(G, objects_layer), lm_map, pos,
                                      visibility_radius, source, raw)
    meta = {"source": "spark_dsg scene graph", "file": source, "label_map": lm_map.source, "units": "m",
            "places_layer": places_layer, "place_components": _components(list(pos), places.edges),
            "visibility_radius": visibility_radius, **counts}
    name = Path(source).stem if source != "scene graph" else "scene graph"
    return {"format": FORMAT, "version": VERSION, "name": name, "meta": meta, "poses": poses, "landmarks": landmarks,
            "edges": edges, "visibility": vis}


def from_scene_graph(scene, ontology: Ontology | str = "paper", vocab=None, *, labels=None,
                     places_layer: str = "PLACES", visibility_radius: float = 2.0,
                     allow_extra_classes: bool = True) -> SemanticMap:
    """A Hydra / Kimera scene graph as a validated :class:`SemanticMap` (see the module docstring).

    Args:
        scene: a ``spark_dsg.DynamicSceneGraph`` or the path of a ``dsg.json``.
        ontology, vocab, allow_extra_classes: as for :func:`~keys_rl.world.load_map`.
        labels, places_layer, visibility_radius: as for :func:`scene_graph_data`.

    Raises:
        KeysRLError: spark_dsg missing, an unreadable file, a missing layer, a bad label
            map; :class:`~keys_rl.world.MapFormatError` when the result breaks the format.
    """
    onto = as_ontology(ontology)
    data = scene_graph_data(scene, labels, places_layer=places_layer, visibility_radius=visibility_radius,
                            ontology=onto.name)
    return parse_map(data, onto, vocab, allow_extra_classes=allow_extra_classes,
                     source=data["meta"]["file"])
