"""Label maps: a scene graph's object labels -> keys_rl landmark classes (``conf/labels/*.yaml``).

A *label* is what a segmenter writes on an object: a name (``"refrigerator"``), or an
integer id whose name lives in a *label space* (Hydra's ``config/label_spaces/*.yaml``:
``uhumans2_apartment`` says 5 = chair, 11 = lamp, 16 = table). A label map says which class
each label becomes; two kinds of file are read by :func:`load_label_map`:

* a **name table** (``conf/labels/hydra.yaml``): ``classes`` (label -> class, or ``null`` to
  drop it) and ``rooms`` (room label -> room name), for one ontology;
* a **label space** (``conf/labels/uhumans2_apartment.yaml``, one per label space Hydra
  ships, written by ``scripts/hydra_label_spaces.py``): ``names`` (id -> name, Hydra's facts)
  and ``ontologies``: per ontology name, a ``classes`` / ``rooms`` table of the names. The
  ontology of the conversion picks its table; a map for a second ontology is one more entry
  under ``ontologies`` (data, no code).

A class may be an ontology class (furniture gets its spawn rules; a *target* class makes the
object a known instance of that target, :mod:`keys_rl.world.spawn`), any other word (an
extra class) or ``null`` (dropped). A label that the map does not list is kept as a class
of its own name. Names match by their word tokens (``chest_of_drawers`` = ``Chest of drawers``).

Example:
    >>> lm = load_label_map("uhumans2_apartment")
    >>> lm.object_class(5), lm.object_class(16), lm.object_class(9), lm.object_class("lamp")
    ('chair', 'dining-table', None, 'lamp')
    >>> lm.ontology, lm.names[11]
    ('paper', 'lamp')
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from keys_rl.conf import CONF_DIR
from keys_rl.errors import KeysRLError
from keys_rl.world.vocab import split_name

__all__ = ["LABELS_DIR", "LabelMap", "label_key", "label_space_table", "label_spaces", "load_label_map"]

LABELS_DIR = CONF_DIR / "labels"


def label_key(label) -> str | int:
    """The lookup key of a label: an int as it is, a name as its lowercased word tokens joined by spaces."""
    return label if isinstance(label, int) else " ".join(split_name(str(label)))


@dataclass(frozen=True)
class LabelMap:
    """A validated label map (:func:`load_label_map`).

    Attributes:
        name: its name; source: where it was read from.
        classes: ``{label key: class name or None (drop)}``; keys are token-normalised names or ints.
        rooms: ``{room label key: room name}``.
        names: ``{label id: name}`` of a label space (empty for a name table).
        ontology: the ontology whose table of a label space was picked (None for a name table).
    """

    name: str
    source: str
    classes: Mapping
    rooms: Mapping
    names: Mapping = field(default_factory=dict)
    ontology: str | None = None

    def knows(self, label) -> bool:
        """Whether ``label`` is listed (by id or by name)."""
        return label_key(label) in self.classes or label in self.names

    def object_class(self, label) -> str | None:
        """The landmark class of ``label``: the mapped class, ``label`` itself if unlisted, or None (dropped).

        An integer label of a label space is read as its name first.
        """
        if isinstance(label, int) and label not in self.classes and label in self.names:
            label = self.names[label]
        mapped = self.classes.get(label_key(label), label)
        return None if mapped is None else str(mapped)

    def room(self, label: str) -> str:
        return str(self.rooms.get(label_key(label), label))


def label_spaces() -> list[str]:
    """The names of the shipped label spaces (``conf/labels/*.yaml`` with ``names``), sorted."""
    out = []
    for path in sorted(LABELS_DIR.glob("*.yaml")):
        with path.open(encoding="utf-8") as f:
            head = f.read(4096)
        if "\nnames:" in head:
            out.append(path.stem)
    return out


def _read(labels) -> tuple[Mapping, str]:
    text = str(labels)
    path = Path(text) if text.endswith((".yaml", ".yml")) or os.sep in text else LABELS_DIR / f"{text}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in LABELS_DIR.glob("*.yaml"))
        raise KeysRLError(f"label map {text!r} not found (looked for {str(path)!r}). Fix: pass one of {known} "
                          "or the path of a YAML file like conf/labels/hydra.yaml.")
    try:
        return yaml.safe_load(path.read_text(encoding="utf-8")), str(path)
    except yaml.YAMLError as err:
        raise KeysRLError(f"label map {str(path)!r} is not valid YAML ({err}).") from None


def _tables(data: Mapping, source: str, ontology: str | None) -> tuple[Mapping, Mapping, dict, str | None]:
    """``(classes, rooms, names, ontology)`` of a name table or of a label space's table for ``ontology``."""
    unknown = sorted(set(data) - {"name", "source", "classes", "rooms", "names", "ontologies"})
    if unknown:
        raise KeysRLError(f"label map {source!r}: unknown entries {unknown}; allowed: name, source, classes, rooms "
                          "(a name table), names, ontologies (a label space).")
    names = data.get("names") or {}
    if not isinstance(names, Mapping) or not all(isinstance(k, int) and isinstance(v, str) for k, v in names.items()):
        raise KeysRLError(f"label map {source!r}: 'names' must map integer label ids to names (`5: chair`).")
    if "ontologies" not in data:
        if not isinstance(data.get("classes"), Mapping):
            raise KeysRLError(f"label map {source!r} must be a mapping with a 'classes' mapping (label -> class or "
                              "null); see conf/labels/hydra.yaml.")
        return data["classes"], data.get("rooms") or {}, dict(names), None
    tables = data["ontologies"]
    if not isinstance(tables, Mapping) or not tables or "classes" in data:
        raise KeysRLError(f"label map {source!r}: 'ontologies' must map ontology names to tables with 'classes' "
                          "(and no top-level 'classes'); see conf/labels/uhumans2_apartment.yaml.")
    onto = "paper" if ontology is None else ontology
    if onto not in tables:
        raise KeysRLError(f"label map {source!r} maps its labels to the classes of the ontologies {sorted(tables)}, "
                          f"not of {onto!r}. Fix: add an `ontologies: {onto}:` table of its names (classes, rooms), "
                          "or pass a label map for that ontology (--labels PATH).")
    table = tables[onto]
    if not isinstance(table, Mapping) or not isinstance(table.get("classes"), Mapping) \
            or set(table) - {"classes", "rooms"}:
        raise KeysRLError(f"label map {source!r}: ontologies.{onto} must be a mapping with 'classes' (and "
                          "optionally 'rooms').")
    return table["classes"], table.get("rooms") or {}, dict(names), onto


def load_label_map(labels: str | os.PathLike | Mapping | LabelMap = "hydra", ontology: str | None = None) -> LabelMap:
    """Reads a label map: a name (``conf/labels/<name>.yaml``), a YAML path, or a mapping (module docstring).

    Args:
        labels: the map.
        ontology: the ontology's name, which picks a label space's table (default ``"paper"``);
            a name table is for whichever ontology its classes belong to.

    Example:
        >>> lm = load_label_map("hydra")
        >>> lm.object_class("chest_of_drawers"), lm.object_class("wall"), lm.object_class("lamp")
        ('drawers', None, 'lamp')
    """
    if isinstance(labels, LabelMap):
        return labels
    data, source = (labels, "<dict>") if isinstance(labels, Mapping) else _read(labels)
    if not isinstance(data, Mapping):
        raise KeysRLError(f"label map {source!r} must be a mapping with a 'classes' mapping (label -> class or null); "
                          "see conf/labels/hydra.yaml.")
    classes, rooms, names, onto = _tables(data, source, ontology)
    for section, table, nullable in (("classes", classes, True), ("rooms", rooms, False)):
        if not isinstance(table, Mapping):
            raise KeysRLError(f"label map {source!r}: '{section}' must be a mapping, got {type(table).__name__}.")
        for k, v in table.items():
            if not ((v is None and nullable) or (isinstance(v, str) and v.strip())):
                raise KeysRLError(f"label map {source!r}: {section}.{k} = {v!r}; expected a class name"
                                  + (" or null (drop the label)." if nullable else "."))
    return LabelMap(str(data.get("name", Path(source).stem)), source, {label_key(k): v for k, v in classes.items()},
                    {label_key(k): v for k, v in rooms.items()}, names, onto)


def label_space_table(names: Mapping[int, str], table: LabelMap, has_vector) -> dict[str, tuple[str | None, str]]:
    """The classes of a label space's names under a name table: ``{name key: (class or None, why)}``.

    The rule (``scripts/hydra_label_spaces.py`` writes its result into ``conf/labels/<space>.yaml``):

    1. a name the table lists gets its class, or is dropped where the table says ``null``
       (structure such as walls and floors, and *coarse* labels that name a category
       rather than one kind of thing, ``furniture``, ``appliance``, ``objects``: no row of
       the hidden spawn model and no place a target would be); ``why`` = ``"table"``;
    2. any other name is kept as a class of its own words where ``has_vector(name)``
       (the bundled word vectors have it; an extra class, or an ontology class of that
       name, such as a target: a known instance); ``why`` = ``"own word"``;
    3. else it is dropped: ``why`` = ``"no word vector"``.

    Example:
        >>> table = label_space_table({5: "chair", 9: "furniture", 11: "lamp", 18: "trashcan"},
        ...                           load_label_map("hydra"), lambda w: w != "trashcan")
        >>> table["chair"], table["furniture"], table["lamp"], table["trashcan"]
        (('chair', 'table'), (None, 'table'), ('lamp', 'own word'), (None, 'no word vector'))
    """
    out = {}
    for name in names.values():
        key = label_key(name)
        if key in out:
            continue
        if key in table.classes:
            out[key] = (table.classes[key], "table")
        elif has_vector(key):
            out[key] = (key, "own word")
        else:
            out[key] = (None, "no word vector")
    return out
