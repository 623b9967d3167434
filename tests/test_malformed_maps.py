"""Malformed and unusual map files: every case is refused with exit 2, no traceback, and a message naming the field
and the fix; a few unusual but valid ones load.

Each case mutates a small valid map (:func:`base`) or writes raw text. All run through :func:`load_map`
(a :class:`MapFormatError`) and through ``python -m keys_rl.maps_io validate`` in-process (exit 2, one paragraph
on stderr); a few run as a real subprocess.
"""

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from keys_rl.maps_io import main as maps_io
from keys_rl.world import MapFormatError, load_map

ROOT = Path(__file__).resolve().parent.parent


def base() -> dict:
    """Three poses in a row (metric: positions), a fridge seen from p0 and a sofa seen from p2."""
    return {
        "format": "keys_rl.map", "version": 1, "name": "tiny flat", "meta": {"units": "m"},
        "poses": [{"id": "p0", "position": [0.0, 0.0], "room": "kitchen"},
                  {"id": "p1", "position": [1.0, 0.0], "room": "kitchen"},
                  {"id": "p2", "position": [2.0, 0.0], "room": "living room"}],
        "landmarks": [{"id": "fridge-1", "class": "fridge", "position": [0.0, 1.0]}, {"id": "sofa-1", "class": "sofa"}],
        "edges": [{"source": "p0", "target": "p1"}, {"source": "p1", "target": "p2"}],
        "visibility": [{"landmark": "fridge-1", "pose": "p0"}, {"landmark": "sofa-1", "pose": "p2"}],
    }


def _set(*path, value):
    def mutate(d):
        *head, last = path
        for key in head:
            d = d[key]
        d[last] = value
    return mutate


def _drop(*path):
    def mutate(d):
        *head, last = path
        for key in head:
            d = d[key]
        del d[last]
    return mutate


def _append(section, record):
    return lambda d: d[section].append(record)


def _deep(n):
    x = []
    for _ in range(n):
        x = [x]
    return x


#: (case id, mutation of base() or the raw file text, words the message must hold: where / field, and the fix)
CASES = [
    # the file
    ("not json", "{'format': 'keys_rl.map'}", ["line 1, column 2", "valid JSON"]),
    ("empty file", "", ["valid JSON"]),
    ("truncated", json.dumps(base())[:-5], ["valid JSON"]),
    ("repeated key", '{"format": "keys_rl.map", "format": "keys_rl.map", "version": 1, "poses": []}',
     ["repeats the key 'format'", "distinct keys"]),
    ("nested too deeply", '{"format": "keys_rl.map", "version": 1, "poses": ' + "[" * 100_000 + "]" * 100_000 + "}",
     ["nested", "too deeply", "Fix:"]),
    ("not utf-8", b"\xff\xfe{}", ["UTF-8"]),
    ("top-level array", "[]", ["the top level", "a JSON object with the fields"]),
    # the top level
    ("format missing", _drop("format"), ["field 'format'", "the field is missing", "'keys_rl.map'"]),
    ("format wrong", _set("format", value="keys.map"), ["field 'format'", "expected the string 'keys_rl.map'"]),
    ("version missing", _drop("version"), ["field 'version'", "the integer 1"]),
    ("version newer", _set("version", value=2), ["field 'version'", "upgrade keys_rl"]),
    ("version a string", _set("version", value="1"), ["field 'version'", "the integer 1", "the string '1'"]),
    ("top field typo", lambda d: d.update(pose=d.pop("poses")), ["field 'pose'", "Did you mean 'poses'?"]),
    ("top field unknown", _set("robot", value="spot"), ["field 'robot'", "Put extra data under 'meta'"]),
    ("name a number", _set("name", value=7), ["field 'name'", "a string or null"]),
    ("meta an array", _set("meta", value=[1]), ["field 'meta'", "a JSON object or null"]),
    ("meta nested deeply", _set("meta", value={"a": _deep(40)}), ["field 'meta'", "at most 32 levels", "Fix: flatten"]),
    ("poses missing", _drop("poses"), ["field 'poses'", "the field is missing"]),
    ("poses empty", _set("poses", value=[]), ["field 'poses'", "at least one pose"]),
    ("poses an object", _set("poses", value={"p0": {}}), ["field 'poses'", "an array of poses objects"]),
    ("landmarks null", _set("landmarks", value=None), ["field 'landmarks'", "an array of landmarks objects"]),
    # poses
    ("pose not an object", _set("poses", 1, value="p1"), ["poses[1]", "an object with the fields"]),
    ("pose id missing", _drop("poses", 1, "id"), ["poses[1]", "field 'id'", "the field is missing"]),
    ("pose id empty", _set("poses", 1, "id", value=" "), ["poses[1]", "field 'id'", "non-empty string or an integer"]),
    ("pose id boolean", _set("poses", 1, "id", value=True), ["field 'id'", "the boolean true"]),
    ("pose id float", _set("poses", 1, "id", value=1.5), ["field 'id'", "the number 1.5"]),
    ("pose id repeated", _set("poses", 2, "id", value="p0"), ["poses[2]", "field 'id'", "poses[0] has the same id"]),
    ("pose field typo", lambda d: d["poses"][0].update(rooms="kitchen"), ["poses[0]", "field 'rooms'", "Did you mean 'room'?"]),
    ("room empty", _set("poses", 0, "room", value=""), ["field 'room'", "a room name (a non-empty string)"]),
    ("room a number", _set("poses", 0, "room", value=3), ["field 'room'", "the number 3"]),
    ("position 1-d", _set("poses", 0, "position", value=[1.0]), ["field 'position'", "[x, y] or [x, y, z]"]),
    ("position a string", _set("poses", 0, "position", value=["1", 2]), ["field 'position'", "2 finite numbers"]),
    ("position NaN", _set("poses", 0, "position", value=[float("nan"), 0.0]), ["field 'position'", "NaN"]),
    ("positions mixed 2-d/3-d", _set("poses", 1, "position", value=[1.0, 0.0, 0.0]),
     ["poses[1]", "field 'position'", "one file uses one dimension"]),
    # landmarks
    ("class missing", _drop("landmarks", 0, "class"), ["landmarks[0]", "field 'class'", "the field is missing"]),
    ("class empty", _set("landmarks", 0, "class", value="  "), ["field 'class'", "non-empty string of words"]),
    ("class a number", _set("landmarks", 0, "class", value=5), ["field 'class'", "the number 5"]),
    ("class is the pose token", _set("landmarks", 0, "class", value="<pose>"), ["field 'class'", "reserved for pose"]),
    ("class without a word vector", _set("landmarks", 0, "class", value="fridgeqq"),
     ["landmarks[0]", "field 'class'", "word vector", "Closest known words", "Fix: rename"]),
    ("landmark id of a pose", _set("landmarks", 1, "id", value="p1"), ["landmarks[1]", "field 'id'", "poses[1] has the same id"]),
    # edges
    ("edge to an unknown pose", _set("edges", 0, "target", value="p9"), ["edges[0]", "field 'target'", "Closest pose ids"]),
    ("edge id of another type", lambda d: (d["poses"][1].update(id=1), d["edges"][0].update(target="1")),
     ["edges[0]", "field 'target'", "must match in type"]),
    ("edge to a landmark", _set("edges", 0, "target", value="fridge-1"),
     ["edges[0]", "field 'target'", "belong under 'visibility'"]),
    ("edge self-loop", _set("edges", 0, "target", value="p0"), ["edges[0]", "field 'target'", "no self-loops"]),
    ("edge repeated reversed", _append("edges", {"source": "p1", "target": "p0"}),
     ["edges[2]", "field 'target'", "edges[0] joins the same poses"]),
    ("edge field typo", lambda d: d["edges"][0].update(lenght=1.0), ["edges[0]", "field 'lenght'", "Did you mean 'length'?"]),
    ("edge length negative", _set("edges", 0, "length", value=-1.0), ["edges[0]", "field 'length'", "a length > 0"]),
    ("edge length zero", _set("edges", 0, "length", value=0), ["edges[0]", "field 'length'", "a length > 0",
                                                               "Fix: merge the two poses"]),
    ("edge length a string", _set("edges", 0, "length", value="1 m"), ["field 'length'", "a finite number"]),
    ("edge length infinite", _set("edges", 0, "length", value=float("inf")), ["field 'length'", "infinities"]),
    ("edge between poses at one place", _set("poses", 1, "position", value=[0.0, 0.0]),
     ["edges[0]", "field 'length'", "have the same position", "Fix: merge the two poses"]),
    ("edge lengths mixed", lambda d: [p.pop("position") for p in d["poses"][1:]] and d["edges"][0].update(length=1.0),
     ["edges[1]", "field 'length'", "Give every pose–pose edge a length, or none"]),
    ("edge source missing", _drop("edges", 1, "source"), ["edges[1]", "field 'source'", "the field is missing"]),
    # visibility
    ("visibility of an unknown landmark", _set("visibility", 0, "landmark", value="fridge-2"),
     ["visibility[0]", "field 'landmark'", "Closest landmark ids: ['fridge-1']"]),
    ("visibility landmark is a pose", _set("visibility", 0, "landmark", value="p1"),
     ["visibility[0]", "field 'landmark'", "one landmark and one pose"]),
    ("visibility pose is a landmark", _set("visibility", 0, "pose", value="sofa-1"), ["visibility[0]", "field 'pose'"]),
    ("visibility repeated", _append("visibility", {"landmark": "fridge-1", "pose": "p0"}),
     ["visibility[2]", "field 'pose'", "visibility[0] has the same pair"]),
    ("visibility pose missing", _drop("visibility", 0, "pose"), ["visibility[0]", "field 'pose'", "the field is missing"]),
]

def _scale(factor):
    """Every position times ``factor`` (the map's shape unchanged, its unit absurd)."""
    return lambda d: [r.update(position=[x * factor for x in r["position"]]) for r in d["poses"] + d["landmarks"]
                      if "position" in r]


#: odd but real values (issue 35): each was accepted, or failed somewhere else, before it was refused here
CASES += [
    ("coordinate 1e39 (no float32)", _set("poses", 1, "position", value=[1e39, 0.0]),
     ["poses[1] (id 'p1')", "field 'position'", "in [-1e+09, 1e+09]", "float32"]),
    ("coordinates at 1e308", _set("poses", 0, "position", value=[1e308, -1e308]), ["poses[0]", "field 'position'"]),
    ("coordinates times 1e30", _scale(1e30), ["poses[1]", "field 'position'", "in [-1e+09, 1e+09]"]),
    ("coordinates times 1e-320 (0 in float32)", _scale(1e-320), ["edges[0]", "field 'length'", "1e-06", "merge"]),
    ("edge length 1e-300 (0 in float32)", lambda d: [e.update(length=1e-300) for e in d["edges"]],
     ["edges[0]", "field 'length'", "in [1e-06, 1e+09]"]),
    ("edge length 1e300", lambda d: [e.update(length=1e300) for e in d["edges"]], ["edges[0]", "field 'length'"]),
    ("newline in an id", lambda d: (d["poses"][0].update(id="p\n0"), d["edges"][0].update(source="p\n0"),
                                    d["visibility"][0].update(pose="p\n0")),
     ["poses[0]", "field 'id'", "printable text", "control character (\\n)"]),
    ("lone surrogate in an id", _set("poses", 0, "id", value="p\ud800"), ["poses[0]", "field 'id'", "lone surrogate"]),
    ("lone surrogate in a room", _set("poses", 1, "room", value="k\udcff"), ["poses[1] (id 'p1')", "field 'room'"]),
    ("tab in a class", _set("landmarks", 1, "class", value="so\tfa"), ["landmarks[1]", "field 'class'", "control"]),
    ("NUL in the name", _set("name", value="flat\x00"), ["the top level", "field 'name'"]),
    ("integer id 2**70", _set("poses", 0, "id", value=2**70), ["poses[0]", "field 'id'", "64-bit"]),
    ("a 5001-digit integer id", '{"format": "keys_rl.map", "version": 1, "poses": [{"id": ' + "9" * 5001 + "}]}",
     ["the file", "JSON that Python can read", "digits"]),
    ("UTF-16 without a byte-order mark", json.dumps(base()).encode("utf-16-le"), ["the file", "UTF-16", "UTF-8"]),
    ("UTF-16 with a byte-order mark", json.dumps(base()).encode("utf-16"), ["the file", "UTF-16"]),
    ("NaN inside meta", _set("meta", value={"scale": float("nan")}), ["field 'meta'", "finite", "NaN"]),
]


def _write(tmp_path, case) -> Path:
    path = tmp_path / "map.json"
    if isinstance(case, bytes):
        path.write_bytes(case)
    elif isinstance(case, str):
        path.write_text(case, encoding="utf-8")
    else:
        data = copy.deepcopy(base())
        case(data)
        path.write_text(json.dumps(data), encoding="utf-8")  # (NaN and Infinity as JSON's extension literals)
    return path


@pytest.mark.parametrize("case, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_a_malformed_map_is_refused_naming_the_field_and_the_fix(case, words, tmp_path, capsys):
    path = _write(tmp_path, case)
    with pytest.raises(MapFormatError) as err:
        load_map(path, "paper")
    msg = str(err.value)
    assert msg.startswith(f"{path}: ") and all(w in msg for w in words), msg
    with pytest.raises(SystemExit) as exit_:
        maps_io(["validate", str(path)])
    out, stderr = capsys.readouterr()
    assert exit_.value.code == 2 and out == "" and stderr.startswith("error: ") and "Traceback" not in stderr
    assert "\n\n" not in stderr.strip()  # one paragraph


def test_the_base_map_and_unusual_valid_variants_load(tmp_path):
    """The base map is valid; so are a byte-order mark, integer ids, 3-d positions, no landmarks at all, classes
    written another way (``TV``), a lamp (an extra class) and a landmark that no pose sees."""
    assert load_map(_write(tmp_path, json.dumps(base())), "paper").num_poses == 3
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf" + json.dumps(base()).encode())
    assert load_map(bom, "paper").name == "tiny flat"
    variants = {
        "integer ids": lambda d: (d["poses"][2].update(id=2), d["edges"][1].update(target=2),
                                  d["visibility"][1].update(pose=2)),
        "3-d": lambda d: [r["position"].append(0.5) for r in d["poses"] + d["landmarks"] if "position" in r],
        "no landmarks": lambda d: (d.pop("landmarks"), d.pop("visibility")),
        "TV": lambda d: d["landmarks"][1].update({"class": "TV"}),
        "lamp": lambda d: d["landmarks"][1].update({"class": "lamp"}),
        "unseen landmark": lambda d: d["visibility"].pop(),
    }
    for name, mutate in variants.items():
        m = load_map(_write(tmp_path, mutate), "paper")
        assert m.num_poses == 3, name
    assert load_map(_write(tmp_path, variants["lamp"]), "paper").extra_classes == ("lamp",)


@pytest.mark.parametrize("name", ["nested too deeply", "edge length zero", "class without a word vector"])
def test_the_cli_exits_2_without_a_traceback(name, tmp_path):
    case, words = next(c[1:] for c in CASES if c[0] == name)
    path = _write(tmp_path, case)
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-m", "keys_rl.maps_io", "validate", str(path)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == "" and "Traceback" not in proc.stderr
    assert proc.stderr.startswith("error: ") and all(w in " ".join(proc.stderr.split()) for w in words), proc.stderr


def test_a_long_repeated_id_is_shortened_in_the_message(tmp_path):
    """A 200,000-character id repeated: the message names it shortened (it was 202 kB, the id twice)."""
    long_id = "x" * 200_000
    path = _write(tmp_path, lambda d: (d["poses"][1].update(id=long_id), d["poses"][2].update(id=long_id)))
    with pytest.raises(MapFormatError) as err:
        load_map(path, "paper")
    msg = str(err.value)
    assert "poses[2]" in msg and "field 'id'" in msg and "200002 characters" in msg and len(msg) < 400 + len(str(path))


def test_integer_and_string_ids_are_different_ids_and_the_message_says_so(tmp_path):
    """Pose ``5`` beside ``"p5"``: an edge to ``"5"`` names the integer 5 as the likely one; ``5`` itself is found."""
    def mixed(target):
        return lambda d: (d["poses"].append({"id": 5}), d["poses"].append({"id": "p5"}),
                          d["edges"].append({"source": "p5", "target": target}), d["poses"][0].pop("position"),
                          [r.pop("position", None) for r in d["poses"]])
    assert load_map(_write(tmp_path, mixed(5)), "paper").num_poses == 5
    with pytest.raises(MapFormatError) as err:
        load_map(_write(tmp_path, mixed("5")), "paper")
    assert "edges[2]" in str(err.value) and "There is a node with id 5" in str(err.value)
