"""The ``keys_rl.map`` format's constants, schema and error (the format itself: :mod:`keys_rl.world.maps`).

Example:
    >>> from keys_rl.world.maps.format import FORMAT, VERSION, MapFormatError
    >>> FORMAT, VERSION
    ('keys_rl.map', 1)
    >>> str(MapFormatError("flat.json", "poses[4]", "a room name", got=3, id="p4", field="room"))
    "flat.json: poses[4] (id 'p4'), field 'room': expected a room name, got the number 3."
"""

from __future__ import annotations

import math
import numbers
import unicodedata
from collections.abc import Mapping

from keys_rl.errors import MESSAGE_VALUE_CHARS, KeysRLError, printable, shorten
from keys_rl.world.vocab import split_name

__all__ = ["FORMAT", "VERSION", "MapFormatError"]

FORMAT = "keys_rl.map"
VERSION = 1

#: the fields of the top-level object
TOP_FIELDS = ("format", "version", "name", "meta", "poses", "landmarks", "edges", "visibility")
#: the fields of each section's records
FIELDS = {
    "poses": ("id", "position", "room"),
    "landmarks": ("id", "class", "position"),
    "edges": ("source", "target", "length"),
    "visibility": ("landmark", "pose"),
}
#: how deep the free-form ``meta`` object may nest (it is kept verbatim, copied and written back)
MAX_META_DEPTH = 32
#: integer ids: a signed 64-bit integer, as every JSON reader and networkx/numpy can hold
MAX_INT_ID = 2**63 - 1
#: the largest coordinate magnitude (any unit): sums of lengths stay far from float32's limit (3.4e38)
MAX_COORDINATE = 1e9
#: the shortest edge length (given or computed from positions): well inside the env's float32, never rounded to 0
MIN_LENGTH = 1e-6
#: the longest edge length
MAX_LENGTH = 1e9
#: the fields a record must have
REQUIRED_FIELDS = {"poses": ("id",), "landmarks": ("id", "class"), "edges": ("source", "target"),
                   "visibility": ("landmark", "pose")}


class _Missing:
    def __repr__(self) -> str:
        return "<missing>"


#: "no value was found" in a :class:`MapFormatError` (``None`` is JSON's ``null``)
MISSING = _Missing()


def json_kind(value) -> str:
    """How a value reads in JSON terms: ``the string 'x'``, ``the number nan``, ``null``."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, numbers.Number):
        return f"the number {value!r}"
    try:
        text = repr(value if not isinstance(value, tuple) else list(value))
    except RecursionError:  # nested deeper than Python's recursion limit
        text = "[[[[...]]]] (nested too deeply to print)" if isinstance(value, (list, tuple)) else "{...}"
    text = printable(shorten(text, MESSAGE_VALUE_CHARS))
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

    def __init__(self, source: str, where: str, expected: str, *, got=MISSING, id=None, field: str | None = None,
                 hint: str | None = None, missing: bool = False):
        loc = where + (f" (id {show(id)})" if id is not None else "") + (f", field {show(field)}" if field else "")
        msg = f"{source}: {loc}: "
        if missing:
            msg += f"the field is missing; expected {expected}."
        else:
            msg += f"expected {expected}" + (f", got {json_kind(got)}" if got is not MISSING else "") + "."
        if hint:
            msg += f" {hint}"
        super().__init__(msg)
        self.source, self.where, self.id, self.field = source, where, id, field


def text_problem(text: str) -> str | None:
    """Why ``text`` (an id, room, class or map name) cannot be printed as it is, or None: it holds a control
    character (newline, tab, NUL, ...) or a lone surrogate (not Unicode text; no UTF-8 file or terminal takes it).

    Example:
        >>> text_problem("küche 2"), text_problem("p\\ud800"), text_problem("a\\nb")
        (None, 'a lone surrogate (\\\\ud800), which is no Unicode character', 'a control character (\\\\n)')
    """
    for c in text:
        kind = unicodedata.category(c)
        if kind == "Cs":
            return f"a lone surrogate ({repr(c)[1:-1]}), which is no Unicode character"
        if kind == "Cc":
            return f"a control character ({repr(c)[1:-1]})"
    return None


def show(value) -> str:
    """``repr(value)`` for a message: unprintable characters escaped, long values shortened.

    Example:
        >>> print(show("p\\n1"), show(7), show("x" * 1000))
        'p\\n1' 7 'xxxxxxxxxxxxxxxxxxxxxxxxxx...(1002 characters)...xxxxxxxx'
    """
    return printable(shorten(repr(value), MESSAGE_VALUE_CHARS))


def nesting_depth(value, limit: int) -> int:
    """How deep JSON arrays and objects nest in ``value`` (0 for a scalar, 1 for ``[]``), counted up to ``limit + 1``.

    Example:
        >>> nesting_depth({"a": [1, {"b": []}]}, 32), nesting_depth([[[[]]]], 2), nesting_depth("x", 2)
        (4, 3, 0)
    """
    def containers(items):
        return [x for x in items if isinstance(x, (Mapping, list, tuple))]

    depth, level = 0, containers([value])
    while level and depth <= limit:
        depth += 1
        level = containers([v for x in level for v in (x.values() if isinstance(x, Mapping) else x)])
    return depth


def meta_problem(meta) -> tuple[str, str] | None:
    """``(expected, hint)`` when ``meta`` cannot be kept and written back as strict JSON, else None.

    Example:
        >>> meta_problem({"units": "m"}), meta_problem({"scale": float("nan")})[0]
        (None, 'a JSON object of finite numbers (strict JSON has no NaN or Infinity)')
    """
    if nesting_depth(meta, MAX_META_DEPTH) > MAX_META_DEPTH:
        return (f"a JSON object nested at most {MAX_META_DEPTH} levels deep",
                "It is kept verbatim with the map (copied, written back). Fix: flatten it.")
    level = [meta]
    while level:
        for x in level:
            if isinstance(x, float) and not math.isfinite(x):
                return ("a JSON object of finite numbers (strict JSON has no NaN or Infinity)",
                        f"It holds {x}, which no map file can be written with. Fix: null or a string instead.")
        level = [v for x in level if isinstance(x, (Mapping, list, tuple)) for v in (x.values() if isinstance(x, Mapping) else x)]
    return None


def class_key(name: str) -> tuple:
    """What two class names must share to be the same class: their word tokens (``"TV"`` = ``"tv"``)."""
    return tuple(split_name(name))
