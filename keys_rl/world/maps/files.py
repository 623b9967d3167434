"""``keys_rl.map`` JSON files: :func:`load_map` reads and validates one, :func:`save_map` writes one.

The file is read with :mod:`json` only; nothing in it is ever executed.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from keys_rl.errors import printable, shorten
from keys_rl.world.maps.format import MAX_INT_ID, MapFormatError, json_kind
from keys_rl.world.maps.parse import parse_map
from keys_rl.world.maps.semantic_map import SemanticMap
from keys_rl.world.ontology import Ontology, as_ontology

__all__ = ["load_map", "save_map"]


class _RepeatedKey(ValueError):
    """A JSON object repeats a key (Python's ``json`` would keep the last value)."""


def _reject_duplicate_keys(pairs):
    out = {}
    for key, value in pairs:
        if key in out:
            raise _RepeatedKey(f"an object repeats the key {printable(shorten(repr(key)))} (first {json_kind(out[key])}, "
                               f"then {json_kind(value)})")
        out[key] = value
    return out


def load_map(path_or_dict, ontology: Ontology | str = "paper", vocab=None, *,
             allow_extra_classes: bool = True) -> SemanticMap:
    """Reads and validates a ``keys_rl.map`` file (or an already parsed mapping).

    Args:
        path_or_dict: a path to a JSON file, or a mapping in the same schema.
        ontology: an :class:`~keys_rl.world.Ontology` or a name/path for
            :meth:`Ontology.load <keys_rl.world.Ontology.load>`; it fixes the class ids.
        vocab: the word vectors every landmark class must have: a
            :class:`~keys_rl.world.WordVectors`, a ``vocab`` config / source name for
            :func:`~keys_rl.world.load_vectors`, ``None`` (the bundled table, the package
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
    onto = as_ontology(ontology)
    if not isinstance(path_or_dict, (str, os.PathLike)):  # already parsed data
        return parse_map(path_or_dict, onto, vocab, allow_extra_classes=allow_extra_classes, source="<dict>")
    path = Path(path_or_dict)
    source = str(path)
    if not path.is_file():
        raise MapFormatError(source, "the file", "an existing keys_rl.map JSON file",
                             hint="Check the path (relative paths start at the current directory).")
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8-sig")  # (a byte-order mark, as some Windows editors write, is skipped)
    except UnicodeDecodeError as err:
        raise MapFormatError(source, "the file", "UTF-8 encoded JSON text", hint=_encoding_hint(raw, err)) from None
    if "\0" in text:
        raise MapFormatError(source, "the file", "UTF-8 encoded JSON text", hint=_encoding_hint(raw, None))
    try:
        data = json.loads(text, object_pairs_hook=_reject_duplicate_keys)
    except RecursionError:
        raise MapFormatError(source, "the file", "JSON nested a few levels deep (a map is an object of arrays of flat "
                             "objects)", hint="It nests arrays or objects too deeply for Python's JSON reader. Fix: "
                             "write the map in the keys_rl.map schema (docs/map_format.md).") from None
    except json.JSONDecodeError as err:
        raise MapFormatError(source, f"line {err.lineno}, column {err.colno}", "valid JSON", hint=f"({err.msg})") from None
    except _RepeatedKey as err:
        raise MapFormatError(source, "the file", "JSON objects with distinct keys", hint=f"{str(err)[0].upper()}{str(err)[1:]}.") from None
    except ValueError as err:  # e.g. an integer of more digits than Python converts
        raise MapFormatError(source, "the file", "JSON that Python can read", hint=f"({shorten(str(err), 200)}) "
                             f"Integer ids have at most {len(str(MAX_INT_ID))} digits.") from None
    return parse_map(data, onto, vocab, allow_extra_classes=allow_extra_classes, source=source)


def _encoding_hint(raw: bytes, err) -> str:
    """Why ``raw`` is not UTF-8 text, and how to fix it (UTF-16 files are the usual case)."""
    utf16 = raw[:2] in (b"\xff\xfe", b"\xfe\xff") or (len(raw) > 3 and (raw[1:2] == b"\0" or raw[0:1] == b"\0"))
    if utf16:
        return "The file looks UTF-16 encoded (zero bytes between the characters). Fix: save it as UTF-8."
    return f"({err}) Fix: save the file as UTF-8." if err else "The file holds zero bytes. Fix: save it as UTF-8 text."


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
