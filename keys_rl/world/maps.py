r"""Real semantic maps as files: the ``keys_rl.map`` JSON format, its validation and conversions.

A semantic graph map (what an object-based SLAM system builds, or what the generator
draws) has *pose nodes*, the places the robot has been, and *landmark nodes*, the mapped
furniture. Pose–pose edges are traversable; a landmark–pose link says that the landmark
is in reach of (visible from) the pose. One file holds one map (full reference:
``docs/map_format.md``)::

    {
      "format": "keys_rl.map",
      "version": 1,
      "name": "flat 3b",                                    (optional)
      "meta": {"frame": "map", "units": "m"},               (optional, kept verbatim)
      "poses":      [{"id": "p0", "position": [0.5, 1.0], "room": "kitchen"}, ...],
      "landmarks":  [{"id": "fridge-1", "class": "fridge", "position": [0.1, 1.9]}, ...],
      "edges":      [{"source": "p0", "target": "p1", "length": 0.8}, ...],
      "visibility": [{"landmark": "fridge-1", "pose": "p0"}, ...]
    }

``position`` (2 or 3 numbers, one dimension for the whole file), ``room`` and
``length`` are optional; ``landmarks``, ``edges`` and ``visibility`` may be omitted
(empty). Ids are strings or integers, unique over poses *and* landmarks, and compared
exactly (``1`` and ``"1"`` differ). The file is read with :mod:`json` only; nothing in
it is ever executed.

**Class ids.** A map's *class table* (:attr:`SemanticMap.classes`) is the ontology's
table (:attr:`keys_rl.world.Ontology.classes`) followed by the map's *extra*
landmark classes, in order of first appearance. A landmark class matches an ontology
class when both have the same word tokens (:func:`keys_rl.world.vocab.split_name`:
``"TV"`` = ``"tv"``, ``"kitchen table"`` = ``"kitchen-table"``) and then takes the
ontology's spelling and id, so a map that uses only ontology classes has exactly the
class ids of the generator's maps. Any other class (``"lamp"``) is allowed if the
vocabulary has a word vector for it (``allow_extra_classes=False`` refuses it): a GCN
policy only ever sees word vectors, so it can read such a landmark, but the hidden spawn
models of :mod:`keys_rl.world` know nothing about it. :meth:`SemanticMap.with_classes`
appends more names (e.g. a query's target word) without changing any existing id.

**Edge lengths.** An edge's length is its ``length`` field, else the Euclidean distance
between the positions of its two poses. Either every pose–pose edge has a length
(a metric map) or none has (distances count hops); a mix is an error.

Example:
    >>> from keys_rl.world.maps import load_map
    >>> m = load_map("examples/apartment.json", "paper")
    >>> m.num_poses, m.num_landmarks, m.extra_classes
    (32, 20, ())
    >>> td = m.to_layout()                       # the env's layout tensors, batch [1]
    >>> td["node_class"].shape, td["edge_index"].shape
    (torch.Size([1, 52]), torch.Size([1, 2, 97]))
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import json
import math
import numbers
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.world.ontology import POSE_TOKEN, Ontology
from keys_rl.world.vocab import UnknownWordError, WordVectors, load_vectors, split_name
from keys_rl.world.generator import WorldConfig

__all__ = [
    "FORMAT",
    "VERSION",
    "MapFormatError",
    "SemanticMap",
    "from_generated",
    "from_networkx",
    "load_map",
    "save_map",
]

FORMAT = "keys_rl.map"
VERSION = 1

_TOP_FIELDS = ("format", "version", "name", "meta", "poses", "landmarks", "edges", "visibility")
_FIELDS = {
    "poses": ("id", "position", "room"),
    "landmarks": ("id", "class", "position"),
    "edges": ("source", "target", "length"),
    "visibility": ("landmark", "pose"),
}
_REQUIRED = {"poses": ("id",), "landmarks": ("id", "class"), "edges": ("source", "target"), "visibility": ("landmark", "pose")}


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


_MISSING = _Missing()


def _json_kind(value) -> str:
    """How a value reads in JSON terms: ``the string 'x'``, ``the number nan``, ``null``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, numbers.Number):
        return f"the number {value!r}"
    text = repr(value if not isinstance(value, tuple) else list(value))
    text = text if len(text) <= 60 else text[:57] + "..."
    if isinstance(value, str):
        return f"the string {text}"
    if isinstance(value, (list, tuple)):
        return f"the array {text}"
    if isinstance(value, Mapping):
        return f"the object {text}"
    return f"{text} ({type(value).__name__})"


class MapFormatError(KeysRLError, ValueError):
    """A map (file, dict or networkx graph) breaks the ``keys_rl.map`` format.

    The message names the source, the record (``edges[12]``), its id where it has one,
    the field, what was expected and what was found, e.g.::

        flat.json: landmarks[3] (id 'l3'), field 'class': expected a class name with a
        word vector in the bundled GloVe-6B-50d table, got the string 'sofabed'. ...

    Attributes:
        source (str): the file path, ``"<dict>"`` or ``"networkx graph"``.
        where (str): the record, e.g. ``"poses[4]"`` or ``"the top level"``.
        id: the record's id (``None`` if it has none or it is the broken field).
        field (str | None): the offending field.
    """

    def __init__(self, source: str, where: str, expected: str, *, got=_MISSING, id=None, field: str | None = None,
                 hint: str | None = None, missing: bool = False):
        loc = where + (f" (id {id!r})" if id is not None else "") + (f", field {field!r}" if field else "")
        msg = f"{source}: {loc}: "
        if missing:
            msg += f"the field is missing; expected {expected}."
        else:
            msg += f"expected {expected}" + (f", got {_json_kind(got)}" if got is not _MISSING else "") + "."
        if hint:
            msg += f" {hint}"
        super().__init__(msg)
        self.source, self.where, self.id, self.field = source, where, id, field


# ---------------------------------------------------------------------------- the map
@dataclass(frozen=True, eq=False)
class SemanticMap:
    """One semantic graph map: pose nodes, landmark nodes, traversable edges, visibility links.

    Build it with :func:`load_map`, :func:`from_networkx` or :func:`from_generated`; they
    validate the input. Nodes are indexed poses first, then landmarks — the node order
    of :meth:`to_layout` (pose ``i`` is node ``i``, landmark ``j`` is node ``P + j``).

    Attributes:
        pose_ids (tuple): original ids of the ``P`` poses, in file order.
        landmark_ids (tuple): original ids of the ``L`` landmarks.
        landmark_classes (tuple[str]): class name of each landmark (the ontology's
            spelling where it matches an ontology class).
        classes (tuple[str]): the class table, ``ontology.classes`` + :attr:`extra_classes`.
        num_ontology_classes (int): length of the ontology's part of :attr:`classes`.
        edges (Tensor): ``[2, E_p]`` int64 pose indices of the traversable edges.
        visibility (Tensor): ``[2, E_v]`` int64 ``(landmark index, pose index)`` pairs.
        edge_lengths (Tensor | None): ``[E_p]`` float64 lengths; ``None`` on a hop map.
        pose_positions (Tensor | None): ``[P, D]`` float64 (``D`` = 2 or 3), NaN rows where
            a pose has no position; ``None`` when no node has one.
        landmark_positions (Tensor | None): ``[L, D]`` float64, likewise.
        pose_rooms (tuple[str | None]): room of each pose, ``None`` where not given.
        name (str | None): the map's name.
        meta (dict): the file's free-form ``meta`` object.
        source (str): where the map was read from.
    """

    pose_ids: tuple
    landmark_ids: tuple
    landmark_classes: tuple
    classes: tuple
    num_ontology_classes: int
    edges: torch.Tensor
    visibility: torch.Tensor
    edge_lengths: torch.Tensor | None = None
    pose_positions: torch.Tensor | None = None
    landmark_positions: torch.Tensor | None = None
    pose_rooms: tuple = ()
    name: str | None = None
    meta: dict = field(default_factory=dict)
    source: str = "<dict>"

    def __repr__(self) -> str:
        metric = "hops" if self.edge_lengths is None else "lengths"
        return (f"SemanticMap(name={self.name!r}, poses={self.num_poses}, landmarks={self.num_landmarks}, "
                f"edges={self.edges.shape[1]} ({metric}), visibility={self.visibility.shape[1]}, "
                f"extra_classes={list(self.extra_classes)})")

    # -------------------------------------------------------------- sizes, ids
    @property
    def num_poses(self) -> int:
        return len(self.pose_ids)

    @property
    def num_landmarks(self) -> int:
        return len(self.landmark_ids)

    @property
    def num_nodes(self) -> int:
        return self.num_poses + self.num_landmarks

    @property
    def node_ids(self) -> tuple:
        """Ids of all nodes in layout order (poses, then landmarks)."""
        return (*self.pose_ids, *self.landmark_ids)

    @property
    def extra_classes(self) -> tuple:
        """The class names of this map that the ontology does not have."""
        return self.classes[self.num_ontology_classes:]

    @property
    def rooms(self) -> tuple:
        """The distinct rooms of the poses, in order of first appearance."""
        return tuple(dict.fromkeys(r for r in self.pose_rooms if r is not None))

    @property
    def landmark_class_ids(self) -> torch.Tensor:
        """``[L]`` int64: each landmark's row in :attr:`classes`."""
        index = {c: i for i, c in enumerate(self.classes)}
        return torch.tensor([index[c] for c in self.landmark_classes], dtype=torch.long)

    def pose_index(self, pose_id) -> int:
        """The index (= node index) of the pose with id ``pose_id``."""
        return self._node_index(pose_id, self.pose_ids, "pose")

    def landmark_index(self, landmark_id) -> int:
        """The index of the landmark with id ``landmark_id`` (its node index is ``P + index``)."""
        return self._node_index(landmark_id, self.landmark_ids, "landmark")

    @staticmethod
    def _node_index(node_id, ids: tuple, kind: str) -> int:
        for i, x in enumerate(ids):
            if x == node_id and type(x) is type(node_id):
                return i
        close = difflib.get_close_matches(str(node_id), [str(x) for x in ids], n=3)
        raise KeysRLError(f"this map has no {kind} with id {node_id!r}; closest {kind} ids: {close or list(ids[:3])}.")

    # ------------------------------------------------------------------ classes
    def class_id(self, name: str) -> int:
        """The row of ``name`` in :attr:`classes` (names match by word tokens: ``"TV"`` = ``"tv"``).

        Raises:
            KeysRLError: the name is not in the table; :meth:`with_classes` adds it.
        """
        key = _class_key(name)
        for i, c in enumerate(self.classes):
            if i and _class_key(c) == key:
                return i
        raise KeysRLError(
            f"class {name!r} is not in this map's class table (the ontology's classes and the map's extra "
            f"landmark classes {list(self.extra_classes)}). Add it with SemanticMap.with_classes([{name!r}])."
        )

    def with_classes(self, names: Sequence[str]) -> SemanticMap:
        """A copy whose class table ends with those of ``names`` it does not have yet.

        Existing class ids never change, so layouts of the copy equal the original's. This
        is how a query adds a target word that is neither an ontology class nor in the map.

        Example:
            >>> m = load_map("examples/apartment.json", "paper")
            >>> m2 = m.with_classes(["scissors", "fridge"])   # fridge is already there
            >>> m2.classes[-1], len(m2.classes) - len(m.classes)
            ('scissors', 1)
        """
        if isinstance(names, str):
            names = [names]
        table, keys = list(self.classes), {_class_key(c) for c in self.classes[1:]}
        for name in names:
            if not isinstance(name, str) or not split_name(name) or name.strip() == POSE_TOKEN:
                raise KeysRLError(f"class name {name!r} is invalid: expected a non-empty word or phrase.")
            if _class_key(name) not in keys:
                keys.add(_class_key(name))
                table.append(" ".join(name.split()))
        return dataclasses.replace(self, classes=tuple(table))

    # ------------------------------------------------------------------ layouts
    def to_layout(self, world_capacity: WorldConfig | tuple[int, int] | None = None) -> TensorDict:
        """The map as the env's layout tensors (:func:`keys_rl.world.generate_layouts` format).

        Node slots: poses ``[0, P)``, landmarks ``[P, P + L)``, then padding. Edge slots:
        the ``E_p`` pose–pose edges (file order, as given), then the ``E_v``
        ``(landmark node, pose node)`` visibility edges (file order), then padding
        (``edge_index`` 0, ``edge_mask`` False).

        Args:
            world_capacity: pad to an env's sizes: a :class:`~keys_rl.world.WorldConfig`
                (``N = num_nodes``, ``E = num_edges``) or ``(N, E)``; ``None``: no padding,
                ``N = P + L`` and ``E = E_p + E_v``.

        Returns:
            A TensorDict of batch size ``[1]`` with ``node_class``, ``node_mask``,
            ``pose_mask`` ``[1, N]``, ``edge_index [1, 2, E]``, ``edge_mask [1, E]`` and
            ``edge_length [1, E]`` (float32: pose–pose edge lengths, 1.0 each on a hop map,
            0 elsewhere). ``node_class`` holds rows of :attr:`classes`.

        Raises:
            KeysRLError: the map does not fit ``world_capacity``.
        """
        P, L = self.num_poses, self.num_landmarks
        Ep, Ev = self.edges.shape[1], self.visibility.shape[1]
        if world_capacity is None:
            N, E = P + L, Ep + Ev
        elif isinstance(world_capacity, WorldConfig):
            N, E = world_capacity.num_nodes, world_capacity.num_edges
        else:
            N, E = (int(x) for x in world_capacity)
        if P + L > N or Ep + Ev > E:
            raise KeysRLError(
                f"map {self.name or self.source!r} has {P} poses + {L} landmarks = {P + L} nodes and "
                f"{Ep} + {Ev} = {Ep + Ev} edges, but the capacity is {N} nodes and {E} edges. Use a larger "
                "world (env.world.num_poses / landmarks_max / edges_per_landmark) or to_layout() without capacity."
            )
        node_class = torch.zeros(N, dtype=torch.long)
        node_class[P:P + L] = self.landmark_class_ids
        node_mask = torch.arange(N) < P + L
        pose_mask = torch.arange(N) < P
        edge_index = torch.zeros(2, E, dtype=torch.long)
        edge_index[:, :Ep] = self.edges
        edge_index[0, Ep:Ep + Ev] = self.visibility[0] + P
        edge_index[1, Ep:Ep + Ev] = self.visibility[1]
        edge_mask = torch.arange(E) < Ep + Ev
        edge_length = torch.zeros(E, dtype=torch.float32)
        edge_length[:Ep] = 1.0 if self.edge_lengths is None else self.edge_lengths.float()
        return TensorDict(
            {
                K.NODE_CLASS: node_class,
                K.NODE_MASK: node_mask,
                K.POSE_MASK: pose_mask,
                K.EDGE_INDEX: edge_index,
                K.EDGE_MASK: edge_mask,
                K.EDGE_LENGTH: edge_length,
            },
            batch_size=[],
        ).unsqueeze(0)

    # ------------------------------------------------------------ conversions
    def to_dict(self) -> dict:
        """The map as a ``keys_rl.map`` object (JSON-ready: ids, names, floats, lists)."""

        def pos(table, i):
            if table is None or torch.isnan(table[i]).any():
                return {}
            return {"position": table[i].tolist()}

        out = {"format": FORMAT, "version": VERSION}
        if self.name is not None:
            out["name"] = self.name
        if self.meta:
            out["meta"] = self.meta
        out["poses"] = [
            {"id": pid, **pos(self.pose_positions, i), **({"room": r} if (r := self.pose_rooms[i]) is not None else {})}
            for i, pid in enumerate(self.pose_ids)
        ]
        out["landmarks"] = [
            {"id": lid, "class": self.landmark_classes[j], **pos(self.landmark_positions, j)}
            for j, lid in enumerate(self.landmark_ids)
        ]
        lengths = None if self.edge_lengths is None else self.edge_lengths.tolist()
        out["edges"] = [
            {"source": self.pose_ids[a], "target": self.pose_ids[b], **({"length": lengths[k]} if lengths else {})}
            for k, (a, b) in enumerate(self.edges.t().tolist())
        ]
        out["visibility"] = [
            {"landmark": self.landmark_ids[j], "pose": self.pose_ids[i]} for j, i in self.visibility.t().tolist()
        ]
        return out

    def to_networkx(self):
        """The map as an undirected :class:`networkx.Graph`.

        Nodes keep their ids and carry ``kind`` (``"pose"`` / ``"landmark"``), ``room``,
        ``class`` and ``position`` (a tuple) where present; pose–pose edges carry
        ``kind="traversable"`` and ``length`` (metric maps), visibility edges
        ``kind="visibility"``. ``G.graph`` holds ``name`` and ``meta``.
        :func:`from_networkx` reads the same attributes back.
        """
        nx = _import_networkx()
        G = nx.Graph(name=self.name or "", meta=dict(self.meta))
        for i, pid in enumerate(self.pose_ids):
            attrs = {"kind": "pose"}
            if self.pose_rooms[i] is not None:
                attrs["room"] = self.pose_rooms[i]
            if self.pose_positions is not None and not torch.isnan(self.pose_positions[i]).any():
                attrs["position"] = tuple(self.pose_positions[i].tolist())
            G.add_node(pid, **attrs)
        for j, lid in enumerate(self.landmark_ids):
            attrs = {"kind": "landmark", "class": self.landmark_classes[j]}
            if self.landmark_positions is not None and not torch.isnan(self.landmark_positions[j]).any():
                attrs["position"] = tuple(self.landmark_positions[j].tolist())
            G.add_node(lid, **attrs)
        lengths = None if self.edge_lengths is None else self.edge_lengths.tolist()
        for k, (a, b) in enumerate(self.edges.t().tolist()):
            G.add_edge(self.pose_ids[a], self.pose_ids[b], kind="traversable",
                       **({"length": lengths[k]} if lengths else {}))
        for j, i in self.visibility.t().tolist():
            G.add_edge(self.landmark_ids[j], self.pose_ids[i], kind="visibility")
        return G


# --------------------------------------------------------------------- validation
def _class_key(name: str) -> tuple:
    return tuple(split_name(name))


def _close(word, pool, n: int = 3) -> list:
    strings = {str(p): p for p in pool}
    return [strings[s] for s in difflib.get_close_matches(str(word), list(strings), n=n, cutoff=0.5)]


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


class _Parser:
    """Validates a ``keys_rl.map`` mapping and builds the :class:`SemanticMap`."""

    def __init__(self, source: str, ontology: Ontology, vocab, allow_extra_classes: bool):
        self.source, self.ontology, self.vocab = source, ontology, vocab
        self.allow_extra = allow_extra_classes
        self.ids: dict = {}  # id -> (section, index)
        self.dim: tuple[int, str] | None = None  # (coordinates, where first seen)

    def error(self, where, expected, **kw) -> MapFormatError:
        return MapFormatError(self.source, where, expected, **kw)

    # ----------------------------------------------------------------- fields
    def node_id(self, value, where: str, field: str, rid=None):
        if isinstance(value, str) and value.strip():
            return value
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            return int(value)
        raise self.error(where, "an id: a non-empty string or an integer", got=value, id=rid, field=field)

    def number(self, value, where, rid, field, what="a finite number"):
        if not _is_number(value):
            raise self.error(where, what, got=value, id=rid, field=field)
        if not math.isfinite(value):
            raise self.error(where, what + " (NaN and infinities are not allowed)", got=value, id=rid, field=field)
        return float(value)

    def position(self, value, where, rid):
        if hasattr(value, "tolist") and not isinstance(value, (list, tuple)):
            value = value.tolist()  # numpy arrays / tensors from networkx attributes
        if not isinstance(value, (list, tuple)) or len(value) not in (2, 3):
            raise self.error(where, "a position [x, y] or [x, y, z]", got=value, id=rid, field="position")
        coords = [self.number(v, where, rid, "position", f"{len(value)} finite numbers") for v in value]
        if self.dim is None:
            self.dim = (len(coords), where)
        elif self.dim[0] != len(coords):
            raise self.error(where, f"{self.dim[0]} coordinates like the first position ({self.dim[1]}); "
                             "one file uses one dimension", got=value, id=rid, field="position")
        return coords

    def record(self, section: str, i: int, rec) -> tuple[str, object]:
        where = f"{section}[{i}]"
        allowed = _FIELDS[section]
        if not isinstance(rec, Mapping):
            raise self.error(where, f"an object with the fields {list(allowed)}", got=rec)
        rid = rec.get("id") if section in ("poses", "landmarks") and isinstance(rec.get("id"), (str, int)) else None
        for key in rec:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                raise self.error(where, f"only the fields {list(allowed)}", id=rid, field=str(key),
                                 hint=f"Did you mean {close[0]!r}?" if close else "Remove the field.")
        for key in _REQUIRED[section]:
            if key not in rec:
                what = {"id": "an id (a string or an integer)", "class": "a class name (a string)",
                        "source": "a pose id", "target": "a pose id", "landmark": "a landmark id",
                        "pose": "a pose id"}[key]
                raise self.error(where, what, id=rid, field=key, missing=True)
        return where, rid

    def reference(self, value, where: str, field: str, kind: str) -> int:
        """The index of the ``kind`` node (``"poses"``/``"landmarks"``) that ``value`` names."""
        value = self.node_id(value, where, field)
        hit = self.ids.get(value)  # ids are str or int (never bool / float), so dict lookup is exact
        noun = "pose" if kind == "poses" else "landmark"
        if hit is None:
            hint = None
            twin = [x for x in self.ids if str(x) == str(value)]
            if twin:
                hint = f"There is a node with id {twin[0]!r}: ids must match in type too (string vs integer)."
            else:
                close = _close(value, [x for x, h in self.ids.items() if h[0] == kind])
                hint = f"Closest {noun} ids: {close}." if close else f"No {noun} id is close to it."
            raise self.error(where, f"the id of a {noun} defined under '{kind}'", got=value, field=field, hint=hint)
        if hit[0] != kind:
            other = "pose" if hit[0] == "poses" else "landmark"
            hint = ("landmark–pose links belong under 'visibility'; 'edges' joins poses only."
                    if _section_of(where) == "edges" else "a visibility link joins one landmark and one pose.")
            raise self.error(where, f"the id of a {noun}", got=value, field=field,
                             hint=f"{value!r} is a {other} ({hit[0]}[{hit[1]}]); {hint}")
        return hit[1]

    # ------------------------------------------------------------------ whole
    def parse(self, data) -> SemanticMap:
        top = "the top level"
        if not isinstance(data, Mapping):
            raise self.error(top, "a JSON object with the fields 'format', 'version', 'poses', ...", got=data)
        for key in data:
            if key not in _TOP_FIELDS:
                close = difflib.get_close_matches(str(key), _TOP_FIELDS, n=1)
                raise self.error(top, f"only the fields {list(_TOP_FIELDS)}", field=str(key),
                                 hint=f"Did you mean {close[0]!r}?" if close else "Put extra data under 'meta'.")
        if "format" not in data:
            raise self.error(top, f"the string {FORMAT!r}", field="format", missing=True)
        if data["format"] != FORMAT:
            raise self.error(top, f"the string {FORMAT!r}", field="format", got=data["format"])
        if "version" not in data:
            raise self.error(top, f"the integer {VERSION}", field="version", missing=True)
        version = data["version"]
        if not isinstance(version, int) or isinstance(version, bool) or version != VERSION:
            hint = ("The file was written by a newer keys_rl; upgrade keys_rl."
                    if isinstance(version, int) and not isinstance(version, bool) and version > VERSION else None)
            raise self.error(top, f"the integer {VERSION}", field="version", got=version, hint=hint)
        name = data.get("name")
        if name is not None and not isinstance(name, str):
            raise self.error(top, "a string or null", field="name", got=name)
        meta = data.get("meta")
        if meta is not None and not isinstance(meta, Mapping):
            raise self.error(top, "a JSON object or null", field="meta", got=meta)
        sections = {}
        for section in ("poses", "landmarks", "edges", "visibility"):
            value = data.get(section, _MISSING if section == "poses" else [])
            if value is _MISSING:
                raise self.error(top, "a non-empty array of pose objects", field="poses", missing=True)
            if not isinstance(value, (list, tuple)):
                raise self.error(top, f"an array of {section} objects", field=section, got=value)
            sections[section] = value
        if not sections["poses"]:
            raise self.error(top, "at least one pose node: a map without poses has nowhere to go",
                             field="poses", got=[])

        # nodes
        pose_ids, rooms, pose_pos = [], [], []
        for i, rec in enumerate(sections["poses"]):
            where, rid = self.record("poses", i, rec)
            pid = self.add_id(rec["id"], "poses", i, where)
            room = rec.get("room")
            if room is not None and not (isinstance(room, str) and room.strip()):
                raise self.error(where, "a room name (a non-empty string) or null", id=pid, field="room", got=room)
            pose_ids.append(pid)
            rooms.append(room)
            pose_pos.append(self.position(rec["position"], where, pid) if rec.get("position") is not None else None)
        lm_ids, lm_names, lm_pos = [], [], []
        for j, rec in enumerate(sections["landmarks"]):
            where, rid = self.record("landmarks", j, rec)
            lid = self.add_id(rec["id"], "landmarks", j, where)
            cls = rec["class"]
            if not isinstance(cls, str) or not split_name(cls):
                raise self.error(where, "a class name (a non-empty string of words)", id=lid, field="class", got=cls)
            if cls.strip() == POSE_TOKEN:
                raise self.error(where, f"a landmark class; {POSE_TOKEN!r} is reserved for pose nodes", id=lid,
                                 field="class", got=cls)
            lm_ids.append(lid)
            lm_names.append(cls)
            lm_pos.append(self.position(rec["position"], where, lid) if rec.get("position") is not None else None)

        # edges
        edges, given, seen = [], [], {}
        for k, rec in enumerate(sections["edges"]):
            where, _ = self.record("edges", k, rec)
            a = self.reference(rec["source"], where, "source", "poses")
            b = self.reference(rec["target"], where, "target", "poses")
            if a == b:
                raise self.error(where, "two different poses (no self-loops)", field="target", got=rec["target"])
            pair = (min(a, b), max(a, b))
            if pair in seen:
                raise self.error(where, "an edge between two poses that no other edge joins", field="target",
                                 got=rec["target"], hint=f"edges[{seen[pair]}] joins the same poses (edges are undirected).")
            seen[pair] = k
            length = None
            if rec.get("length") is not None:
                length = self.number(rec["length"], where, None, "length")
                if length < 0:
                    raise self.error(where, "a length >= 0", field="length", got=rec["length"])
            edges.append((a, b))
            given.append(length)
        vis, seen = [], {}
        for k, rec in enumerate(sections["visibility"]):
            where, _ = self.record("visibility", k, rec)
            j = self.reference(rec["landmark"], where, "landmark", "landmarks")
            i = self.reference(rec["pose"], where, "pose", "poses")
            if (j, i) in seen:
                raise self.error(where, "a landmark–pose pair listed once", field="pose", got=rec["pose"],
                                 hint=f"visibility[{seen[j, i]}] has the same pair.")
            seen[j, i] = k
            vis.append((j, i))

        lengths = self.edge_lengths(edges, given, pose_pos, pose_ids)
        classes, names = self.resolve_classes(lm_names, lm_ids)
        dim = self.dim[0] if self.dim else None

        def table(rows):
            if dim is None:
                return None
            return torch.tensor([r if r is not None else [math.nan] * dim for r in rows], dtype=torch.float64).reshape(-1, dim)

        return SemanticMap(
            pose_ids=tuple(pose_ids),
            landmark_ids=tuple(lm_ids),
            landmark_classes=tuple(names),
            classes=classes,
            num_ontology_classes=len(self.ontology.classes),
            edges=torch.tensor(edges, dtype=torch.long).reshape(-1, 2).t().contiguous(),
            visibility=torch.tensor(vis, dtype=torch.long).reshape(-1, 2).t().contiguous(),
            edge_lengths=None if lengths is None else torch.tensor(lengths, dtype=torch.float64),
            pose_positions=table(pose_pos),
            landmark_positions=table(lm_pos),
            pose_rooms=tuple(rooms),
            name=name,
            meta=dict(meta or {}),
            source=self.source,
        )

    def add_id(self, value, section: str, index: int, where: str):
        nid = self.node_id(value, where, "id")
        prev = self.ids.get(nid)
        if prev is not None:
            raise self.error(where, "an id that no other node has", id=nid, field="id",
                             hint=f"{prev[0]}[{prev[1]}] has the same id (pose and landmark ids share one namespace).")
        self.ids[nid] = (section, index)
        return nid

    def edge_lengths(self, edges, given, pose_pos, pose_ids):
        lengths = []
        for (a, b), length in zip(edges, given):
            if length is None and pose_pos[a] is not None and pose_pos[b] is not None:
                length = math.dist(pose_pos[a], pose_pos[b])
            lengths.append(length)
        if all(x is None for x in lengths):
            return None
        k = next((k for k, x in enumerate(lengths) if x is None), None)
        if k is not None:
            m = next(k for k, x in enumerate(lengths) if x is not None)
            raise self.error(
                f"edges[{k}]", "a 'length' (or positions on both of its poses), because other edges have lengths",
                field="length", missing=True,
                hint=f"It joins {pose_ids[edges[k][0]]!r} and {pose_ids[edges[k][1]]!r}, while e.g. edges[{m}] has "
                     f"length {lengths[m]:g}. Give every pose–pose edge a length, or none "
                     "(then distances count hops).",
            )
        return lengths

    def resolve_classes(self, names, lm_ids):
        onto = {}
        for c in self.ontology.classes[1:]:
            onto.setdefault(_class_key(c), c)
        resolved, extra, first = [], {}, {}
        for j, name in enumerate(names):
            key = _class_key(name)
            if key in onto:
                resolved.append(onto[key])
            elif not self.allow_extra:
                close = difflib.get_close_matches(name, list(self.ontology.classes[1:]), n=3, cutoff=0.4)
                raise self.error(
                    f"landmarks[{j}]", f"a class of ontology {self.ontology.name!r}", id=lm_ids[j], field="class",
                    got=name, hint=f"Closest ontology classes: {close or '(none)'}. Load with "
                                   "allow_extra_classes=True to accept classes outside the ontology.",
                )
            else:
                resolved.append(extra.setdefault(key, " ".join(name.split())))
            first.setdefault(resolved[-1], j)
        if self.vocab is not False:
            wv = self.vocab if isinstance(self.vocab, WordVectors) else load_vectors(self.vocab, words=list(first))
            for cls, j in first.items():
                try:
                    wv.vector(cls)
                except UnknownWordError as err:
                    token = f"Its token {err.word!r} has no vector. " if err.word != " ".join(split_name(cls)) else ""
                    raise self.error(
                        f"landmarks[{j}]", f"a class name with a word vector in the {wv.source}", id=lm_ids[j],
                        field="class", got=cls,
                        hint=f"{token}Closest known words: {', '.join(err.suggestions) or '(none)'}. "
                             "Fix: rename the class to a known word, or load the map with the vocabulary your "
                             "policy uses (vocab=...).",
                    ) from None
        return (*self.ontology.classes, *extra.values()), resolved


def _section_of(where: str) -> str:
    return where.split("[", 1)[0]


def _ontology(ontology) -> Ontology:
    return ontology if isinstance(ontology, Ontology) else Ontology.load(ontology or "paper")


def _reject_duplicate_keys(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"an object repeats the key {key!r} (first {_json_kind(out[key])}, then {_json_kind(value)})")
        out[key] = value
    return out


# --------------------------------------------------------------------- public API
def load_map(path_or_dict, ontology: Ontology | str = "paper", vocab=None, *,
             allow_extra_classes: bool = True) -> SemanticMap:
    """Reads and validates a ``keys_rl.map`` file (or an already parsed mapping).

    Args:
        path_or_dict: a path to a JSON file, or a mapping in the same schema.
        ontology: an :class:`~keys_rl.world.Ontology` or a name/path for
            :meth:`Ontology.load`; it fixes the class ids.
        vocab: the word vectors every landmark class must have: a
            :class:`~keys_rl.world.vocab.WordVectors`, a ``vocab`` config / source name for
            :func:`~keys_rl.world.vocab.load_vectors`, ``None`` (the bundled table, the package
            default) or ``False`` (no check).
        allow_extra_classes: accept landmark classes that the ontology lacks (they get ids
            after the ontology's classes); ``False`` refuses them.

    Returns:
        The :class:`SemanticMap`.

    Raises:
        MapFormatError: the file is missing, not JSON, or breaks the format; the message
            names the record, its id, the field and what was expected.

    Example:
        >>> m = load_map("examples/apartment.json", "paper")
        >>> m.rooms
        ('living room', 'kitchen', 'office', 'bedroom')
    """
    onto = _ontology(ontology)
    if not isinstance(path_or_dict, (str, os.PathLike)):  # already parsed data
        return _Parser("<dict>", onto, vocab, allow_extra_classes).parse(path_or_dict)
    path = Path(path_or_dict)
    source = str(path)
    if not path.is_file():
        raise MapFormatError(source, "the file", "an existing keys_rl.map JSON file",
                             hint="Check the path (relative paths start at the current directory).")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as err:
        raise MapFormatError(source, "the file", "UTF-8 encoded JSON text", hint=str(err)) from None
    try:
        data = json.loads(text, object_pairs_hook=_reject_duplicate_keys)
    except json.JSONDecodeError as err:
        raise MapFormatError(source, f"line {err.lineno}, column {err.colno}", "valid JSON", hint=f"({err.msg})") from None
    except ValueError as err:  # a repeated key
        raise MapFormatError(source, "the file", "JSON objects with distinct keys", hint=f"{str(err)[0].upper()}{str(err)[1:]}.") from None
    return _Parser(source, onto, vocab, allow_extra_classes).parse(data)


def _dumps(data: dict, compact: bool) -> str:
    if compact:
        return json.dumps(data, separators=(",", ":"), allow_nan=False)
    lines = ["{"]
    items = list(data.items())
    for n, (key, value) in enumerate(items):
        end = "," if n < len(items) - 1 else ""
        if isinstance(value, list) and value:
            rows = ",\n".join("    " + json.dumps(v, allow_nan=False) for v in value)
            lines.append(f"  {json.dumps(key)}: [\n{rows}\n  ]{end}")
        else:
            lines.append(f"  {json.dumps(key)}: {json.dumps(value, allow_nan=False)}{end}")
    return "\n".join(lines) + "\n}\n"


def save_map(smap: SemanticMap, path, *, compact: bool = False) -> Path:
    """Writes ``smap`` as a ``keys_rl.map`` JSON file.

    Args:
        smap: the map.
        path: the file to write (its folder must exist).
        compact: no whitespace at all; otherwise one node or edge per line.

    Returns:
        The path written.

    Example:
        >>> m = load_map("examples/apartment.json", "paper")
        >>> save_map(m, "/tmp/flat.json").name
        'flat.json'
    """
    path = Path(path)
    path.write_text(_dumps(smap.to_dict(), compact), encoding="utf-8")
    return path


def _import_networkx():
    try:
        import networkx
    except ImportError as err:
        raise ImportError(
            f"networkx conversion needs the networkx package ({err}). Install it with "
            "`pip install 'keys_rl[graph]'` (or `pip install networkx`)."
        ) from err
    return networkx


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
        ontology, vocab, allow_extra_classes: as for :func:`load_map`.

    Example:
        >>> m = load_map("examples/apartment.json", "paper")
        >>> m2 = from_networkx(m.to_networkx(), "paper")
        >>> m2.num_poses == m.num_poses
        True
    """
    _import_networkx()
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
    return _Parser(source, _ontology(ontology), vocab, allow_extra_classes).parse(data)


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
        >>> from keys_rl.world.generator import WorldConfig, environment
        >>> layouts, _ = environment(0, WorldConfig(), Ontology.load("paper"))
        >>> m = from_generated(layouts, "paper")
        >>> torch.equal(m.to_layout(WorldConfig())["edge_index"], layouts["edge_index"])
        True
        >>> from_generated(layouts, "paper").num_poses
        1000
    """
    onto = _ontology(ontology)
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
    return _Parser("generated layout", onto, False, True).parse(data)
