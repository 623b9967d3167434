"""Hydra / Kimera 3D scene graphs -> keys_rl maps (keys_rl.world.maps.dsg, ``maps_io convert``).

The scene graphs are built with spark_dsg's own API and saved with its own writer, so the
tests read the same ``dsg.json`` that Hydra writes.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from keys_rl import maps_io
from keys_rl.conf import CONF_DIR
from keys_rl.errors import KeysRLError
from keys_rl.evaluate import evaluate
from keys_rl.query import rank
from keys_rl.world import MapFormatError, Ontology
from keys_rl.world.maps.dsg import from_scene_graph, load_label_map, scene_graph_data

dsg = pytest.importorskip("spark_dsg", reason="spark-dsg not installed: pip install 'keys_rl[dsg]' (in the test extra)")

#: object label ids of the test labelspace
LABELS = {1: "refrigerator", 2: "couch", 3: "wall", 4: "plant", 5: "tv_monitor", 6: "kitchen island"}


def _node(attrs_cls, position, **kw):
    a = attrs_cls()
    a.position = np.array(position, dtype=float)
    for k, v in kw.items():
        setattr(a, k, v)
    return a


def home(object_place_edges: bool = True, labelspace: bool = True):
    """A two-room home: places p0..p5 (a chain with a loop closure p5-p0), two rooms, five objects."""
    G = dsg.DynamicSceneGraph()
    P, O, R = dsg.DsgLayers.PLACES, dsg.DsgLayers.OBJECTS, dsg.DsgLayers.ROOMS
    for i in range(6):
        G.add_node(P, dsg.NodeSymbol("p", i), _node(dsg.PlaceNodeAttributes, [1.0 * i, 0.0, 0.0]))
    for i in range(6):
        G.insert_edge(dsg.NodeSymbol("p", i), dsg.NodeSymbol("p", (i + 1) % 6))
    for r, (label, places) in enumerate([(10, (0, 1, 2)), (11, (3, 4, 5))]):
        G.add_node(R, dsg.NodeSymbol("R", r), _node(dsg.RoomNodeAttributes, [1.0 + 3 * r, 0.0, 0.0],
                                                      semantic_label=label))
        for i in places:
            G.insert_edge(dsg.NodeSymbol("R", r), dsg.NodeSymbol("p", i))
    objects = [(1, [0.2, 0.8, 0.9], (0, 1)), (6, [1.6, 0.9, 0.9], (1, 2)), (3, [3.0, 1.0, 1.0], (3,)),
               (2, [4.2, 0.7, 0.4], (4,)), (5, [5.0, 1.2, 1.0], ()), (4, [2.0, -0.4, 0.3], (2,))]
    for k, (label, pos, seen) in enumerate(objects):
        G.add_node(O, dsg.NodeSymbol("O", k), _node(dsg.ObjectNodeAttributes, pos, semantic_label=label))
        for i in seen if object_place_edges else ():
            G.insert_edge(dsg.NodeSymbol("O", k), dsg.NodeSymbol("p", i))
    if labelspace:
        G.set_labelspace(dsg.Labelspace(LABELS), O)
        G.set_labelspace(dsg.Labelspace({10: "kitchen", 11: "living_room"}), R)
    return G


@pytest.fixture()
def scene_file(tmp_path):
    path = tmp_path / "dsg.json"
    home().save(str(path), include_mesh=False)
    return path


def _vis(m):
    return sorted((m.landmark_ids[j], m.pose_ids[i]) for j, i in m.visibility.t().tolist())


def test_places_objects_rooms_and_labels(scene_file):
    m = from_scene_graph(scene_file, "paper")
    assert m.pose_ids == tuple(f"p({i})" for i in range(6))
    assert m.pose_rooms == ("kitchen",) * 3 + ("living room",) * 3
    assert m.edges.shape[1] == 6  # the chain and its loop closure, all traversable
    # wall dropped (null in conf/labels/hydra.yaml); plant kept as an extra class of its own name
    assert dict(zip(m.landmark_ids, m.landmark_classes)) == {
        "O(0)": "fridge", "O(1)": "benchtop", "O(3)": "sofa", "O(4)": "TV", "O(5)": "plant"}
    assert m.extra_classes == ("plant",)
    assert m.meta["labels_dropped"] == {"wall": 1} and m.meta["labels_kept_unmapped"] == ["plant"]
    # object-place edges are the visibility; O(4) has none: the places within 2 m (p(4) 1.85 m, p(5) 1.56 m)
    assert _vis(m) == [("O(0)", "p(0)"), ("O(0)", "p(1)"), ("O(1)", "p(1)"), ("O(1)", "p(2)"), ("O(3)", "p(4)"),
                       ("O(4)", "p(4)"), ("O(4)", "p(5)"), ("O(5)", "p(2)")]
    assert m.meta["objects_without_place_edges"] == 1 and m.meta["place_components"] == 1
    G = home()
    G.remove_edge(dsg.NodeSymbol("p", 2), dsg.NodeSymbol("p", 3))
    G.remove_edge(dsg.NodeSymbol("p", 5), dsg.NodeSymbol("p", 0))
    assert from_scene_graph(G, "paper").meta["place_components"] == 2


def test_no_object_place_edges_derives_visibility_by_radius():
    m = from_scene_graph(home(object_place_edges=False), "paper", visibility_radius=1.0)
    # every kept object: the places within 1 m, else the nearest one
    assert _vis(m) == [("O(0)", "p(0)"), ("O(1)", "p(2)"), ("O(3)", "p(4)"), ("O(4)", "p(5)"), ("O(5)", "p(2)")]
    assert m.meta["objects_without_place_edges"] == 5
    wide = from_scene_graph(home(object_place_edges=False), "paper", visibility_radius=1.5)
    assert ("O(0)", "p(1)") in _vis(wide) and ("O(0)", "p(2)") not in _vis(wide)


def test_label_map_file_integer_labels_and_rooms(tmp_path):
    labels = tmp_path / "mine.yaml"
    labels.write_text("classes:\n  1: fridge\n  2: sofa\n  3: null\n  4: null\n  5: TV\n  6: kitchen table\n")
    m = from_scene_graph(home(labelspace=False), "paper", labels=str(labels))
    assert sorted(m.landmark_classes) == ["TV", "fridge", "kitchen-table", "sofa"] and m.extra_classes == ()
    assert set(m.pose_rooms) == {"R(0)", "R(1)"}  # unnamed rooms: their node symbol
    with pytest.raises(KeysRLError, match="semantic label 1, which .* does not name.*uhumans2_apartment.*add `1: <class>`"):
        from_scene_graph(home(labelspace=False), "paper")  # integer labels unknown to the hydra map


def test_bad_inputs_name_the_fix(tmp_path):
    with pytest.raises(KeysRLError, match="no layer 'MESH_PLACES'"):
        scene_graph_data(home(), places_layer="MESH_PLACES")
    with pytest.raises(KeysRLError, match="does not exist"):
        scene_graph_data(tmp_path / "nope.json")
    (tmp_path / "bad.json").write_text("{}")
    with pytest.raises(KeysRLError, match="could not be read as a spark_dsg scene graph"):
        scene_graph_data(tmp_path / "bad.json")
    with pytest.raises(KeysRLError, match="not found.*hydra"):
        load_label_map("nolabels")
    with pytest.raises(KeysRLError, match=r"classes.sofa = 3"):
        load_label_map({"classes": {"sofa": 3}})
    with pytest.raises(KeysRLError, match="visibility_radius"):
        scene_graph_data(home(), visibility_radius=-1)
    G = home()
    G.set_labelspace(dsg.Labelspace({**LABELS, 4: "zqxwv"}), dsg.DsgLayers.OBJECTS)
    with pytest.raises(MapFormatError, match="zqxwv"):  # a kept label without a word vector: named
        from_scene_graph(G, "paper")


def test_shipped_label_map_targets_the_paper_ontology():
    onto = Ontology.load("paper")
    lm = load_label_map("hydra")
    assert {c for c in lm.classes.values() if c is not None} <= {*onto.furniture, *onto.targets}
    assert load_label_map(CONF_DIR / "labels" / "hydra.yaml").classes == lm.classes


def test_convert_validate_query_evaluate(scene_file, tmp_path, capsys):
    out = tmp_path / "home.json"
    assert maps_io.main(["convert", str(scene_file), str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    assert maps_io.main(["validate", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["meta"]["source"] == "spark_dsg scene graph" and len(data["poses"]) == 6
    best = rank(str(out), "milk", "oracle", top=1)[0]
    assert [lm["class"] for lm in best["landmarks"]] == ["fridge"]
    labels = tmp_path / "nolants.yaml"
    labels.write_text("classes:\n  plant: null\n  refrigerator: fridge\n  couch: sofa\n  tv_monitor: TV\n"
                      "  kitchen island: benchtop\n  wall: null\n")
    assert maps_io.main(["convert", str(scene_file), str(out), "--labels", str(labels)]) == 0
    cfg = OmegaConf.load(CONF_DIR / "env" / "paper.yaml")
    metrics = evaluate("oracle", cfg, "train", 20, seed=0, batch_size=20, progress=False, map=str(out))
    assert metrics["success_rate"] > 0.5 and metrics["map"] == str(out)


def test_convert_cli_errors_exit_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        maps_io.main(["convert", str(tmp_path / "nope.json"), str(tmp_path / "o.json")])
    assert exit_.value.code == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "does not exist" in err and "Traceback" not in err
    assert not (tmp_path / "o.json").exists()


def _edited(scene_file, tmp_path, kind: str, count: int, edit) -> Path:
    """The scene file with ``edit(attributes)`` applied to its first ``count`` nodes of attribute type ``kind``."""
    data = json.loads(scene_file.read_text())
    nodes = [n for n in data["nodes"] if n["attributes"]["type"] == kind][:count]
    for n in nodes:
        edit(n["attributes"])
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    return path


def _convert_exits_2(capsys, *args) -> str:
    with pytest.raises(SystemExit) as exit_:
        maps_io.main(["convert", *map(str, args)])
    out, err = capsys.readouterr()
    assert exit_.value.code == 2 and out == "" and err.startswith("error: ") and "Traceback" not in err
    return " ".join(err.split())


def test_convert_output_paths_that_cannot_be_written_are_one_line(scene_file, tmp_path, capsys):
    """A missing folder, a folder, a path under a file: exit 2 naming the path, nothing written."""
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out, words in ((tmp_path / "no" / "home.json", "does not exist"), (tmp_path, "is a folder"),
                       (blocker / "home.json", "is a file, not a folder")):
        err = _convert_exits_2(capsys, scene_file, out)
        assert str(out) in err and words in err and "Fix:" in err, err
    assert blocker.read_text() == "x"


def test_a_place_without_a_position_is_refused(scene_file, tmp_path, capsys):
    """spark_dsg would put it at [0, 0, 0] in silence (and bend every edge length through it)."""
    path = _edited(scene_file, tmp_path, "PlaceNodeAttributes", 2, lambda a: a.pop("position"))
    err = _convert_exits_2(capsys, path, tmp_path / "home.json")
    assert "place p(0)" in err and "no position" in err and "2 of the 6 places" in err and "Fix:" in err, err
    assert not (tmp_path / "home.json").exists()


def test_objects_without_a_position_are_kept_where_edges_place_them_and_counted(scene_file, tmp_path, capsys):
    """O(0) (the fridge, seen from p0 and p1) keeps its links and loses its position; O(4) (the tv, no
    object-place edge) cannot be placed and is dropped; the summary counts both."""
    data = json.loads(scene_file.read_text())
    objects = [n for n in data["nodes"] if n["attributes"]["type"] == "ObjectNodeAttributes"]
    for n in (objects[0], objects[4]):
        n["attributes"].pop("position")
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    out = tmp_path / "home.json"
    assert maps_io.main(["convert", str(path), str(out)]) == 0
    assert "objects without a position: 1 kept (seen from their places), 1 dropped" in capsys.readouterr().out
    written = json.loads(out.read_text())
    fridge = next(r for r in written["landmarks"] if r["id"] == "O(0)")
    assert "position" not in fridge and "O(4)" not in {r["id"] for r in written["landmarks"]}
    assert {v["pose"] for v in written["visibility"] if v["landmark"] == "O(0)"} == {"p(0)", "p(1)"}
    assert written["meta"]["objects_without_position"] == {"kept": 1, "dropped": 1}


@pytest.mark.parametrize("label", [-5, 2**70])
def test_a_semantic_label_outside_uint32_is_refused(scene_file, tmp_path, capsys, label):
    """spark_dsg reads -5 as 4294967291 and 2**70 as 0; the message names the label as written."""
    path = _edited(scene_file, tmp_path, "ObjectNodeAttributes", 1, lambda a: a.update(semantic_label=label))
    err = _convert_exits_2(capsys, path, tmp_path / "home.json")
    assert "object O(0)" in err and f"semantic label {label}," in err and "2**32 - 1" in err, err


def test_a_huge_position_is_refused_before_anything_is_written(scene_file, tmp_path, capsys):
    path = _edited(scene_file, tmp_path, "PlaceNodeAttributes", 1, lambda a: a.update(position=[1e300, 0.0, 0.0]))
    err = _convert_exits_2(capsys, path, tmp_path / "home.json")
    assert "poses[0]" in err and "field 'position'" in err and not (tmp_path / "home.json").exists(), err
