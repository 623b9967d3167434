"""Validation of a ``keys_rl.map`` mapping into a :class:`~keys_rl.world.SemanticMap`.

The parser reads the top level, then the poses, landmarks, edges and visibility links in
file order, and stops at the first record that breaks the format (:mod:`keys_rl.world.maps`)
with a :class:`~keys_rl.world.MapFormatError` naming it.

Example:
    >>> from keys_rl.world.maps.parse import parse_map
    >>> from keys_rl.world import Ontology
    >>> data = {"format": "keys_rl.map", "version": 1, "poses": [{"id": "a"}, {"id": "b"}],
    ...         "edges": [{"source": "a", "target": "b"}]}
    >>> parse_map(data, Ontology.load("paper"), False, allow_extra_classes=True, source="<dict>").edges
    tensor([[0],
            [1]])
"""

from __future__ import annotations

import difflib
import math
import numbers
from collections.abc import Mapping

import torch

from keys_rl.world.maps.format import (FIELDS, FORMAT, MAX_COORDINATE, MAX_INT_ID, MAX_LENGTH, MIN_LENGTH,
                                       MISSING, REQUIRED_FIELDS, TOP_FIELDS, VERSION, MapFormatError, class_key,
                                       meta_problem, show, text_problem)
from keys_rl.world.maps.semantic_map import SemanticMap
from keys_rl.world.ontology import POSE_TOKEN, Ontology
from keys_rl.world.vector_sources import load_vectors
from keys_rl.world.vocab import UnknownWordError, WordVectors, split_name

__all__ = ["parse_map"]

#: why an edge of length 0 is refused, and the fix
ZERO_LENGTH_HINT = ("A move of length 0 would be free, and path lengths and SPL meaningless (two poses at one place "
                    "are one pose). Fix: merge the two poses into one, or give the edge its travel distance.")


#: why numbers have a range, and the fix
RANGE_HINT = (f"Coordinates are at most {MAX_COORDINATE:g} in magnitude and edge lengths in [{MIN_LENGTH:g}, "
              f"{MAX_LENGTH:g}], in any one unit, so that every distance is exact enough and nonzero in the env's "
              "float32 (docs/map_format.md, Numbers). Fix: write the map in a unit that puts it in range (e.g. metres).")


def parse_map(data, ontology: Ontology, vocab, *, allow_extra_classes: bool, source: str) -> SemanticMap:
    """Validates ``data`` (a parsed ``keys_rl.map`` object) and builds its :class:`SemanticMap`.

    Args:
        data: the parsed JSON object.
        ontology: the ontology that fixes the class ids.
        vocab: word vectors every landmark class must have, as for :func:`~keys_rl.world.load_map`
            (``False``: no check).
        allow_extra_classes: accept landmark classes that the ontology lacks.
        source: where ``data`` came from, for error messages.

    Raises:
        MapFormatError: naming the record, its id, the field and what was expected.
    """
    return _Parser(source, ontology, vocab, allow_extra_classes).parse(data)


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
    def text(self, value, where: str, field: str, what: str, rid=None, noun: str = "a name") -> str:
        """``value`` if it is a non-empty string without control characters or lone surrogates."""
        if not (isinstance(value, str) and value.strip()):
            raise self.error(where, what, got=value, id=rid, field=field)
        problem = text_problem(value)
        if problem:
            raise self.error(where, f"{noun} of printable text", got=value, id=rid, field=field,
                             hint=f"It holds {problem}. Fix: remove it or write it as plain text.")
        return value

    def node_id(self, value, where: str, field: str, rid=None):
        if isinstance(value, numbers.Integral) and not isinstance(value, bool):
            if not -MAX_INT_ID - 1 <= int(value) <= MAX_INT_ID:
                raise self.error(where, "an integer id in [-2**63, 2**63 - 1] (a 64-bit integer)", got=value,
                                 id=rid, field=field, hint="Fix: a shorter number, or a string id.")
            return int(value)
        if not isinstance(value, str):
            raise self.error(where, "an id: a non-empty string or an integer", got=value, id=rid, field=field)
        return self.text(value, where, field, "an id: a non-empty string or an integer", rid, "an id")

    def number(self, value, where, rid, field, what="a finite number", *, low=-MAX_COORDINATE, high=MAX_COORDINATE):
        """``value`` as a float, if it is a finite number in ``[low, high]`` (the stated ranges of the format)."""
        if not _is_number(value):
            raise self.error(where, what, got=value, id=rid, field=field)
        if not math.isfinite(value):
            raise self.error(where, what + " (NaN and infinities are not allowed)", got=value, id=rid, field=field)
        if not low <= value <= high:
            raise self.error(where, f"{what} in [{low:g}, {high:g}]", got=value, id=rid, field=field,
                             hint=RANGE_HINT)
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
        allowed = FIELDS[section]
        if not isinstance(rec, Mapping):
            raise self.error(where, f"an object with the fields {list(allowed)}", got=rec)
        rid = rec.get("id") if section in ("poses", "landmarks") and isinstance(rec.get("id"), (str, int)) else None
        for key in rec:
            if key not in allowed:
                close = difflib.get_close_matches(str(key), allowed, n=1)
                raise self.error(where, f"only the fields {list(allowed)}", id=rid, field=str(key),
                                 hint=f"Did you mean {close[0]!r}?" if close else "Remove the field.")
        for key in REQUIRED_FIELDS[section]:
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
                hint = f"There is a node with id {show(twin[0])}: ids must match in type too (string vs integer)."
            else:
                close = _close(value, [x for x, h in self.ids.items() if h[0] == kind])
                hint = f"Closest {noun} ids: [{', '.join(show(c) for c in close)}]." if close else f"No {noun} id is close to it."
            raise self.error(where, f"the id of a {noun} defined under '{kind}'", got=value, field=field, hint=hint)
        if hit[0] != kind:
            other = "pose" if hit[0] == "poses" else "landmark"
            hint = ("landmark–pose links belong under 'visibility'; 'edges' joins poses only."
                    if _section_of(where) == "edges" else "a visibility link joins one landmark and one pose.")
            raise self.error(where, f"the id of a {noun}", got=value, field=field,
                             hint=f"{show(value)} is a {other} ({hit[0]}[{hit[1]}]); {hint}")
        return hit[1]

    # ------------------------------------------------------------------ whole

    # ------------------------------------------------------------------ whole
    def parse(self, data) -> SemanticMap:
        """The map of ``data``: the top level, the nodes, the links, then the classes."""
        name, meta, sections = self.top_level(data)
        pose_ids, rooms, pose_pos = self.poses(sections["poses"])
        lm_ids, lm_names, lm_pos = self.landmarks(sections["landmarks"])
        edges, given = self.edges(sections["edges"])
        vis = self.visibility(sections["visibility"])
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

    # ------------------------------------------------------------------ steps
    def top_level(self, data) -> tuple:
        """``(name, meta, {section: records})`` of the top-level object, its fields checked."""
        top = "the top level"
        if not isinstance(data, Mapping):
            raise self.error(top, "a JSON object with the fields 'format', 'version', 'poses', ...", got=data)
        for key in data:
            if key not in TOP_FIELDS:
                close = difflib.get_close_matches(str(key), TOP_FIELDS, n=1)
                raise self.error(top, f"only the fields {list(TOP_FIELDS)}", field=str(key),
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
        if name:
            self.text(name, top, "name", "a name")
        meta = data.get("meta")
        if meta is not None and not isinstance(meta, Mapping):
            raise self.error(top, "a JSON object or null", field="meta", got=meta)
        problem = meta_problem(meta) if meta is not None else None
        if problem:
            raise self.error(top, problem[0], field="meta", hint=problem[1])
        sections = {}
        for section in ("poses", "landmarks", "edges", "visibility"):
            value = data.get(section, MISSING if section == "poses" else [])
            if value is MISSING:
                raise self.error(top, "a non-empty array of pose objects", field="poses", missing=True)
            if not isinstance(value, (list, tuple)):
                raise self.error(top, f"an array of {section} objects", field=section, got=value)
            sections[section] = value
        if not sections["poses"]:
            raise self.error(top, "at least one pose node: a map without poses has nowhere to go",
                             field="poses", got=[])
        return name, meta, sections

    def poses(self, records) -> tuple[list, list, list]:
        """``(ids, rooms, positions)`` of the pose records (``None`` where not given)."""
        pose_ids, rooms, pose_pos = [], [], []
        for i, rec in enumerate(records):
            where, rid = self.record("poses", i, rec)
            pid = self.add_id(rec["id"], "poses", i, where)
            room = rec.get("room")
            if room is not None:
                self.text(room, where, "room", "a room name (a non-empty string) or null", pid, "a room name")
            pose_ids.append(pid)
            rooms.append(room)
            pose_pos.append(self.position(rec["position"], where, pid) if rec.get("position") is not None else None)
        return pose_ids, rooms, pose_pos

    def landmarks(self, records) -> tuple[list, list, list]:
        """``(ids, class names as written, positions)`` of the landmark records."""
        lm_ids, lm_names, lm_pos = [], [], []
        for j, rec in enumerate(records):
            where, rid = self.record("landmarks", j, rec)
            lid = self.add_id(rec["id"], "landmarks", j, where)
            cls = rec["class"]
            if not isinstance(cls, str) or not split_name(cls):
                raise self.error(where, "a class name (a non-empty string of words)", id=lid, field="class", got=cls)
            self.text(cls, where, "class", "a class name", lid, "a class name")
            if cls.strip() == POSE_TOKEN:
                raise self.error(where, f"a landmark class; {POSE_TOKEN!r} is reserved for pose nodes", id=lid,
                                 field="class", got=cls)
            lm_ids.append(lid)
            lm_names.append(cls)
            lm_pos.append(self.position(rec["position"], where, lid) if rec.get("position") is not None else None)
        return lm_ids, lm_names, lm_pos

    def edges(self, records) -> tuple[list, list]:
        """``(pose index pairs, given lengths or None)`` of the pose–pose edge records."""
        edges, given, seen = [], [], {}
        for k, rec in enumerate(records):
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
                value = rec["length"]
                if _is_number(value) and value <= 0:
                    raise self.error(where, "a length > 0", field="length", got=value, hint=ZERO_LENGTH_HINT)
                length = self.number(value, where, None, "length", low=MIN_LENGTH, high=MAX_LENGTH)
            edges.append((a, b))
            given.append(length)
        return edges, given

    def visibility(self, records) -> list:
        """``(landmark index, pose index)`` pairs of the visibility records."""
        vis, seen = [], {}
        for k, rec in enumerate(records):
            where, _ = self.record("visibility", k, rec)
            j = self.reference(rec["landmark"], where, "landmark", "landmarks")
            i = self.reference(rec["pose"], where, "pose", "poses")
            if (j, i) in seen:
                raise self.error(where, "a landmark–pose pair listed once", field="pose", got=rec["pose"],
                                 hint=f"visibility[{seen[j, i]}] has the same pair.")
            seen[j, i] = k
            vis.append((j, i))
        return vis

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
                if not MIN_LENGTH <= length <= MAX_LENGTH:
                    k = len(lengths)
                    same = "the same position, so it would be 0 long" if length == 0 else f"positions {length:g} apart"
                    raise self.error(f"edges[{k}]", f"a 'length', or two poses between {MIN_LENGTH:g} and {MAX_LENGTH:g} "
                                     "apart", field="length", missing=True,
                                     hint=f"Its poses {show(pose_ids[a])} and {show(pose_ids[b])} have {same}. "
                                          + (ZERO_LENGTH_HINT if length < MIN_LENGTH else RANGE_HINT))
            lengths.append(length)
        if all(x is None for x in lengths):
            return None
        k = next((k for k, x in enumerate(lengths) if x is None), None)
        if k is not None:
            m = next(k for k, x in enumerate(lengths) if x is not None)
            raise self.error(
                f"edges[{k}]", "a 'length' (or positions on both of its poses), because other edges have lengths",
                field="length", missing=True,
                hint=f"It joins {show(pose_ids[edges[k][0]])} and {show(pose_ids[edges[k][1]])}, while e.g. edges[{m}] has "
                     f"length {lengths[m]:g}. Give every pose–pose edge a length, or none "
                     "(then distances count hops).",
            )
        return lengths

    def resolve_classes(self, names, lm_ids):
        onto = {}
        for c in self.ontology.classes[1:]:
            onto.setdefault(class_key(c), c)
        resolved, extra, first = [], {}, {}
        for j, name in enumerate(names):
            key = class_key(name)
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

