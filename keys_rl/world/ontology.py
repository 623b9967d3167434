"""Ontology: room types, mappable furniture classes, target classes and their spawn rules.

An ontology is data (``conf/ontology/*.yaml``)::

    name: paper
    rooms:          {room type: [furniture class, ...]}
    targets:        {target class: [furniture it may spawn near, ...]}
    unseen_targets: {target class: [furniture, ...]}   # held out from training

**Held-out folds.** ``NAME@fold<k>of<n>`` (e.g. ``household@fold2of5``, also after a file path)
is the ontology ``NAME`` with fold ``k`` of its training targets moved to the unseen targets
(:meth:`Ontology.held_out_fold`): a k-fold study over the objects, each held out once.

It is validated on load and turned into integer tables used by the world generator
and the environment. Every node of a map carries a *class id*, an index into
:attr:`Ontology.classes`::

    classes = ["<pose>"] + furniture + targets + unseen_targets

Class id 0 is the pose token (pose nodes carry the zero word vector, as in the paper).

Example:
    >>> from keys_rl.world.ontology import Ontology
    >>> onto = Ontology.load("paper")
    >>> len(onto.rooms), len(onto.furniture), len(onto.targets), len(onto.unseen_targets)
    (4, 17, 20, 18)
    >>> onto.classes[onto.class_id("fridge")]
    'fridge'
"""

from __future__ import annotations

import difflib
import hashlib
import re
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path

import torch
import yaml

from keys_rl.conf import CONF_DIR
from keys_rl.errors import KeysRLError

POSE_TOKEN = "<pose>"
ONTOLOGY_DIR = CONF_DIR / "ontology"
_FOLD = re.compile(r"^(?P<base>.+)@fold(?P<k>-?\d+)of(?P<n>-?\d+)$")


class OntologyError(KeysRLError, ValueError):
    """A malformed ontology file; the message names the file and the entry."""


def _name_list(value, where: str) -> list[str]:
    if not isinstance(value, (list, tuple)) or not value:
        raise OntologyError(f"{where}: expected a non-empty list of class names, got {value!r}.")
    names = []
    for v in value:
        if not isinstance(v, str) or not v.strip():
            raise OntologyError(f"{where}: class names must be non-empty strings, got {v!r}.")
        names.append(v.strip())
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise OntologyError(f"{where}: duplicate class names {dup}.")
    return names


@dataclass(frozen=True)
class Ontology:
    """A validated ontology. Build it with :meth:`load` or :meth:`from_dict`.

    Attributes:
        name: the ontology's name.
        rooms: room type names, in file order.
        room_furniture: per room, the furniture classes that can be mapped there.
        furniture: all mappable classes (C_map), in order of first appearance.
        targets: training target classes with their allowed furniture.
        unseen_targets: held-out target classes with their allowed furniture.
        source: where it was read from (used in error messages).
    """

    name: str
    rooms: tuple[str, ...]
    room_furniture: tuple[tuple[str, ...], ...]
    furniture: tuple[str, ...]
    targets: Mapping[str, tuple[str, ...]]
    unseen_targets: Mapping[str, tuple[str, ...]]
    source: str = "<dict>"

    @classmethod
    def load(cls, name_or_path: str | Path = "paper") -> Ontology:
        """Reads ``conf/ontology/<name>.yaml`` or a YAML file path (safe loader); ``@fold<k>of<n>`` after
        either holds out fold ``k`` of ``n`` (:meth:`held_out_fold`)."""
        fold = _FOLD.match(str(name_or_path))
        if fold:
            return cls.load(fold["base"]).held_out_fold(int(fold["k"]), int(fold["n"]))
        path = Path(name_or_path)
        if not path.suffix:
            path = ONTOLOGY_DIR / f"{name_or_path}.yaml"
        if not path.is_file():
            known = sorted(p.stem for p in ONTOLOGY_DIR.glob("*.yaml"))
            raise OntologyError(
                f"ontology file {path} does not exist. Use one of {known} "
                f"(ontology=NAME) or the path of a YAML file."
            )
        stat = path.stat()  # a file read before and unchanged since: the same (frozen) ontology, not parsed again
        return _load_file(cls, str(path), stat.st_mtime_ns, stat.st_size)

    @classmethod
    def from_dict(cls, data: Mapping, source: str = "<dict>") -> Ontology:
        """Validates a mapping with keys ``rooms``, ``targets``, ``unseen_targets``.

        Raises:
            OntologyError: naming ``source`` and the offending entry.
        """
        if not isinstance(data, Mapping):
            raise OntologyError(f"{source}: expected a mapping with 'rooms' and 'targets', got {type(data).__name__}.")
        data = dict(data)
        for key in ("rooms", "targets"):
            if not isinstance(data.get(key), Mapping) or not data[key]:
                raise OntologyError(f"{source}: missing or empty '{key}' (a mapping of name -> list of furniture).")
        unknown = set(data) - {"name", "rooms", "targets", "unseen_targets", "path"}
        if unknown:
            raise OntologyError(f"{source}: unknown top-level entries {sorted(unknown)}; allowed: name, rooms, targets, unseen_targets.")
        rooms, room_furniture, furniture = [], [], []
        for room, items in data["rooms"].items():
            items = _name_list(items, f"{source}: rooms.{room}")
            rooms.append(str(room))
            room_furniture.append(tuple(items))
            furniture += [f for f in items if f not in furniture]

        def rules(section: str) -> dict[str, tuple[str, ...]]:
            out = {}
            for target, allowed in (data.get(section) or {}).items():
                where = f"{source}: {section}.{target}"
                allowed = _name_list(allowed, where)
                bad = [f for f in allowed if f not in furniture]
                if bad:
                    hints = {b: difflib.get_close_matches(b, furniture, n=2) for b in bad}
                    raise OntologyError(
                        f"{where}: unknown furniture {bad} (closest: {hints}). Spawn rules may only "
                        f"name furniture listed under 'rooms': {sorted(furniture)}."
                    )
                if target in furniture:
                    raise OntologyError(f"{where}: '{target}' is also a furniture class; targets are never mapped.")
                out[str(target)] = tuple(allowed)
            return out

        targets, unseen = rules("targets"), rules("unseen_targets")
        both = sorted(set(targets) & set(unseen))
        if both:
            raise OntologyError(f"{source}: {both} listed under both 'targets' and 'unseen_targets'.")
        return cls(
            name=str(data.get("name", Path(source).stem)),
            rooms=tuple(rooms),
            room_furniture=tuple(room_furniture),
            furniture=tuple(furniture),
            targets=targets,
            unseen_targets=unseen,
            source=source,
        )

    def held_out_fold(self, k: int, n: int) -> Ontology:
        """This ontology with fold ``k`` of ``n`` of its training targets moved to its unseen targets.

        The targets are ordered by the SHA-1 of their names (fixed on every machine, and independent
        of the file's order) and dealt round-robin into ``n`` folds of near-equal size. The file's own
        unseen targets stay unseen, after the fold's. The result is named ``<name>@fold<k>of<n>``.

        Raises:
            OntologyError: ``n < 2``, ``k`` outside ``0..n-1``, or fewer targets than folds.

        Example:
            >>> onto = Ontology.load("household@fold0of5")
            >>> onto.name, len(onto.unseen_targets), len(onto.targets) + len(onto.unseen_targets)
            ('household@fold0of5', 49, 242)
            >>> folds = [set(Ontology.load("household").held_out_fold(k, 5).unseen_targets) for k in range(5)]
            >>> sum(map(len, folds)) == len(set().union(*folds)) == 242
            True
        """
        if not (isinstance(n, int) and n >= 2 and isinstance(k, int) and 0 <= k < n):
            raise OntologyError(f"{self.source}: fold {k} of {n} is invalid: use NAME@fold<k>of<n> with n >= 2 "
                                f"and 0 <= k < n, e.g. {self.name}@fold0of5.")
        if len(self.targets) < n:
            raise OntologyError(f"{self.source}: {len(self.targets)} training targets cannot make {n} folds; use fewer folds.")
        order = sorted(self.targets, key=lambda t: hashlib.sha1(t.encode("utf-8")).hexdigest())
        held = {t for i, t in enumerate(order) if i % n == k}
        return Ontology(
            name=f"{self.name}@fold{k}of{n}", rooms=self.rooms, room_furniture=self.room_furniture,
            furniture=self.furniture, targets={t: f for t, f in self.targets.items() if t not in held},
            unseen_targets={**{t: f for t, f in self.targets.items() if t in held}, **self.unseen_targets},
            source=f"{self.source}@fold{k}of{n}",
        )

    # ----------------------------------------------------------------- tables
    @cached_property
    def classes(self) -> tuple[str, ...]:
        """All class names; the index is the class id used in maps."""
        return (POSE_TOKEN, *self.furniture, *self.targets, *self.unseen_targets)

    @cached_property
    def _index(self) -> dict[str, int]:
        return {c: i for i, c in enumerate(self.classes)}

    def class_id(self, name: str) -> int:
        """The class id of ``name``; raises ``KeyError`` naming the known classes."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"class {name!r} is not in ontology {self.name!r}; known: {list(self.classes[1:])}") from None

    def target_ids(self, which: str = "seen") -> torch.Tensor:
        """Class ids of the ``"seen"`` (training) or ``"unseen"`` target classes."""
        if which not in ("seen", "unseen"):
            raise KeysRLError(f"target set {which!r} is invalid: use 'seen' or 'unseen'.")
        names = self.targets if which == "seen" else self.unseen_targets
        if not names:
            raise KeysRLError(f"ontology {self.name!r} ({self.source}) defines no {which} targets.")
        return torch.tensor([self._index[t] for t in names], dtype=torch.long)

    @cached_property
    def allowed(self) -> torch.Tensor:
        """``[C, C]`` bool: ``allowed[t, f]`` iff target class t may spawn near furniture f."""
        out = torch.zeros(len(self.classes), len(self.classes), dtype=torch.bool)
        for t, fs in {**self.targets, **self.unseen_targets}.items():
            out[self._index[t], [self._index[f] for f in fs]] = True
        return out

    @cached_property
    def room_table(self) -> tuple[torch.Tensor, torch.Tensor]:
        """``(table [R, Fmax] class ids padded with 0, counts [R])`` for sampling furniture by room."""
        fmax = max(len(f) for f in self.room_furniture)
        table = torch.zeros(len(self.rooms), fmax, dtype=torch.long)
        for r, fs in enumerate(self.room_furniture):
            table[r, : len(fs)] = torch.tensor([self._index[f] for f in fs])
        counts = torch.tensor([len(f) for f in self.room_furniture])
        return table, counts


def as_ontology(ontology: Ontology | str | Path | None) -> Ontology:
    """``ontology`` itself if it is an :class:`Ontology`, else :meth:`Ontology.load` of it (``None``: ``"paper"``).

    The one place where an argument that takes an ontology or its name/path is turned into
    an :class:`Ontology`.

    Example:
        >>> onto = as_ontology("paper")
        >>> as_ontology(onto) is onto, as_ontology(None).name
        (True, 'paper')
    """
    return ontology if isinstance(ontology, Ontology) else Ontology.load(ontology or "paper")


@lru_cache(maxsize=32)
def _load_file(cls, path: str, mtime_ns: int, size: int) -> Ontology:
    """:meth:`Ontology.load` of one version of a file (a run loads the same ontology for every env it builds)."""
    try:
        data = yaml.safe_load(Path(path).read_text())
    except yaml.YAMLError as e:
        raise OntologyError(f"{path}: not valid YAML ({e}).") from None
    return cls.from_dict(data, source=path)
