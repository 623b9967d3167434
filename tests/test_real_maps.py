"""Real homes as scene graphs come (issue #33): Hydra's label spaces by name, objects already in the map, maps in pieces.

The scene graphs have the shape of a real Hydra export (the uHumans2 apartment of spark_dsg's own
tests): integer semantic labels and no labelspace, objects attached to places, a places graph in
several pieces, small objects (a pillow) among the furniture. They are built with spark_dsg's API.
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.baselines import OraclePriorPolicy, make_baseline
from keys_rl.conf import CONF_DIR
from keys_rl.errors import KeysRLError
from keys_rl.evaluate import evaluate
from keys_rl.query import JSON_SCHEMA, main as query_main, query
from keys_rl.world import Ontology, WorldConfig, generate_layouts, load_map, load_vectors, save_map
from keys_rl.world.maps.labels import label_space_table, label_spaces, load_label_map

dsg = pytest.importorskip("spark_dsg", reason="spark-dsg not installed: pip install 'keys_rl[dsg]' (in the test extra)")
from keys_rl.world.maps.dsg import from_scene_graph  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
#: uHumans2 apartment ids (conf/labels/uhumans2_apartment.yaml): bed, couch, table, chair, lamp, books
UH = {"bed": 14, "couch": 7, "table": 16, "chair": 5, "lamp": 11, "books": 2}
#: ADE20K (conf/labels/ade20k_full.yaml) ids of a segmenter that sees small objects
ADE = {"wall": 0, "bed": 7, "sofa": 23, "lamp": 36, "pillow": 57, "table": 15}


def _attrs(cls, position, **kw):
    a = cls()
    a.position = np.array(position, dtype=float)
    for k, v in kw.items():
        setattr(a, k, v)
    return a


def real_shape(objects: list[tuple[int, int]], pieces: tuple[int, ...] = (10, 3), label_space: str | None = None):
    """Places in ``pieces`` chains (one metre apart, 10 m between pieces), objects ``(label id, place)`` attached
    to a place each (the place as their parent, as Hydra writes them), integer labels, no labelspace."""
    G = dsg.DynamicSceneGraph()
    k = 0
    for p, size in enumerate(pieces):
        for i in range(size):
            G.add_node(dsg.DsgLayers.PLACES, dsg.NodeSymbol("p", k), _attrs(dsg.PlaceNodeAttributes, [i, 10.0 * p, 0]))
            if i:
                G.insert_edge(dsg.NodeSymbol("p", k - 1), dsg.NodeSymbol("p", k))
            k += 1
    for j, (label, place) in enumerate(objects):
        G.add_node(dsg.DsgLayers.OBJECTS, dsg.NodeSymbol("O", j),
                   _attrs(dsg.ObjectNodeAttributes, [place % 10, 0.5, 0.8], semantic_label=label))
        G.insert_edge(dsg.NodeSymbol("p", place), dsg.NodeSymbol("O", j))
    if label_space:
        G.metadata.add({"label_space": label_space})
    return G


APARTMENT = [(UH["bed"], 1), (UH["couch"], 4), (UH["table"], 6), (UH["chair"], 6), (UH["lamp"], 7),
             (UH["couch"], 11)]
BEDROOM = [(ADE["bed"], 1), (ADE["sofa"], 5), (ADE["table"], 7), (ADE["lamp"], 2), (ADE["wall"], 3),
           (ADE["pillow"], 8)]


# ----------------------------------------------------------------------- (1) label spaces by name
def test_integer_labels_convert_with_a_hydra_label_space_by_name():
    m = from_scene_graph(real_shape(APARTMENT), "paper", labels="uhumans2_apartment")
    assert sorted(m.landmark_classes) == ["bed", "chair", "dining-table", "lamp", "sofa", "sofa"]
    assert m.extra_classes == ("lamp",)
    named = from_scene_graph(real_shape(APARTMENT, label_space="uhumans2_apartment"), "paper")  # metadata names it
    assert named.landmark_classes == m.landmark_classes
    with pytest.raises(KeysRLError, match="semantic label 14.*shipped: .*mpcat40.*uhumans2_apartment"):
        from_scene_graph(real_shape(APARTMENT), "paper")  # no labelspace, no label map that names the ids


def test_shipped_label_spaces_follow_the_stated_rule():
    """Every conf/labels/<space>.yaml is what scripts/hydra_label_spaces.py writes from its own names (so an
    edit of the name table without a rerun fails here), and every kept class has a bundled vector."""
    spec = importlib.util.spec_from_file_location("hydra_label_spaces", ROOT / "scripts" / "hydra_label_spaces.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    wv, onto = load_vectors(), Ontology.load("paper")
    spaces = label_spaces()
    assert {"uhumans2_apartment", "mpcat40", "ade20k_full", "ade20k_mp3d"} <= set(spaces)
    for space in spaces:
        path = CONF_DIR / "labels" / f"{space}.yaml"
        data = OmegaConf.to_container(OmegaConf.load(path))
        assert script.render(space, data["names"], {"paper": "hydra"}, data["source"]) == path.read_text()
        lm = load_label_map(space)
        for label in data["names"]:
            cls = lm.object_class(label)
            assert cls is None or cls in onto.classes or cls in wv, (space, label, cls)
    uh = load_label_map("uhumans2_apartment")
    assert [uh.object_class(i) for i in (5, 11, 16, 9, 1, 2)] == ["chair", "lamp", "dining-table", None, None, "book"]
    table = label_space_table({1: "furniture", 2: "zqxwv", 3: "vase"}, load_label_map("hydra"), lambda w: w in wv)
    assert table == {"furniture": (None, "table"), "zqxwv": (None, "no word vector"), "vase": ("vase", "own word")}


def test_the_build_script_reads_a_hydra_checkout(tmp_path):
    spec = importlib.util.spec_from_file_location("hydra_label_spaces", ROOT / "scripts" / "hydra_label_spaces.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    spaces = tmp_path / "config" / "label_spaces"
    spaces.mkdir(parents=True)
    (spaces / "tiny_label_space.yaml").write_text(
        "total_semantic_labels: 3\nlabel_names:\n  - {label: 0, name: wall}\n  - {label: 1, name: couch}\n"
        "  - {label: 2, name: Books}\n")
    found, where = script.read_hydra(tmp_path, git=False)
    assert found == {"tiny": {0: "wall", 1: "couch", 2: "Books"}} and where == str(tmp_path)
    text = script.render("tiny", found["tiny"], {"paper": "hydra"}, where)
    (tmp_path / "tiny.yaml").write_text(text)
    lm = load_label_map(str(tmp_path / "tiny.yaml"))
    assert [lm.object_class(i) for i in range(3)] == [None, "sofa", "book"]


def test_a_second_ontology_table_is_data():
    space = {"names": {1: "couch", 2: "pillow"},
             "ontologies": {"paper": {"classes": {"couch": "sofa"}}, "mine": {"classes": {"couch": "settee"}}}}
    assert load_label_map(space).object_class(1) == "sofa"
    assert load_label_map(space, "mine").object_class(1) == "settee"
    assert load_label_map(space, "mine").object_class(2) == "pillow"  # unlisted: its own name
    with pytest.raises(KeysRLError, match=r"ontologies \['mine', 'paper'\], not of 'household'.*ontologies: household"):
        load_label_map(space, "household")


# ----------------------------------------------------------------------- (3) maps in pieces
@pytest.fixture(scope="module")
def pieces_map(tmp_path_factory):
    path = tmp_path_factory.mktemp("real") / "apartment.json"
    save_map(from_scene_graph(real_shape(APARTMENT), "paper", labels="uhumans2_apartment"), path)
    return path


def test_evaluate_with_path_metrics_on_a_map_in_pieces(pieces_map, capsys):
    cfg = OmegaConf.load(CONF_DIR / "env" / "paper.yaml")
    for policy in ("oracle", "random", "oracle_travel"):
        m = evaluate(policy, cfg, "train", 40, seed=0, batch_size=40, progress=False, map=str(pieces_map))
        assert m["map_piece"] == {"poses": 10, "of_poses": 13, "pieces": 2, "sizes": [10, 3], "landmarks": 5,
                                  "of_landmarks": 6}
        assert 0.0 < m["spl"] <= 1.0 and m["success_rate"] > 0
    assert "2 pieces ([10, 3] poses)" in capsys.readouterr().out
    whole = evaluate("oracle", cfg, "train", 20, seed=0, batch_size=20, progress=False, map=str(pieces_map), path=False)
    assert "map_piece" not in whole


def test_travel_experiment_on_a_map_in_pieces(pieces_map):
    travel = OmegaConf.load(CONF_DIR / "experiment" / "travel.yaml")
    cfg = OmegaConf.merge(OmegaConf.load(CONF_DIR / "env" / "paper.yaml"), travel.env)
    m = evaluate("oracle_travel", cfg, "train", 20, seed=0, batch_size=20, progress=False, map=str(pieces_map),
                 path=False)  # travel costs and the history's distance column measure paths without eval.path
    assert m["map_piece"]["poses"] == 10 and m["success_rate"] > 0


# ----------------------------------------------------------------------- (2) objects already in the map
@pytest.fixture(scope="module")
def bedroom(tmp_path_factory):
    path = tmp_path_factory.mktemp("real") / "bedroom.json"
    save_map(from_scene_graph(real_shape(BEDROOM, pieces=(10,)), "paper", labels="ade20k_full"), path)
    return path


def test_query_ranks_the_pose_that_sees_a_known_instance_first(bedroom):
    for policy in ("keys_rl/data/generalist.pt", "random", "oracle"):
        r = query(str(bedroom), "pillow", str(ROOT / policy) if policy.endswith(".pt") else policy)
        first = r.ranking(1)[0]
        assert first["pose"] == "p(8)" and first["known_instance"], policy
        assert first["probability"] == pytest.approx(0.8, abs=1e-6) or policy == "oracle"
        assert first["probability"] >= 0.8 - 1e-6
    for policy in ("oracle", "keys_rl/data/generalist.pt"):  # no evidence: the ranking as without the pillow
        assert query(str(bedroom), "pillow", str(ROOT / policy) if policy.endswith(".pt") else policy,
                     instance_stays=0.0).ranking(1)[0]["pose"] != "p(8)"
    with pytest.raises(KeysRLError, match="instance_stays 1.5 is invalid"):
        query(str(bedroom), "pillow", "oracle", instance_stays=1.5)


def test_env_spawns_and_oracles_read_known_instances(bedroom):
    m = load_map(str(bedroom), "paper")
    pillow, seer = m.class_id("pillow"), m.pose_index("p(8)")
    for stays in (1.0, 0.3):
        env = SemanticMapEnv(batch_size=200, seed=0, layouts=m.to_layout(), privileged=True,
                             world=WorldConfig(instance_stays=stays))
        td = env.reset()
        rows = td[K.TARGET] == pillow
        assert rows.any()
        p = td[K.ORACLE_PROB][rows][:, seer]
        assert bool((p >= stays - 1e-6).all())
        prior = OraclePriorPolicy(world=WorldConfig(instance_stays=stays)).scores(td)[rows][:, seer]
        assert bool((prior >= stays - 1e-6).all()) and (stays < 1 or bool((prior > 1 - 1e-6).all()))
        if stays == 1.0:  # the known instance always holds the pillow: the oracle finds it at once
            out = env.step(make_baseline("oracle", seed=0)(td))
            assert bool(out["next", "reward"][rows].eq(1).all())


def test_generated_maps_with_stale_sightings():
    onto = Ontology.load("paper")
    cfg = WorldConfig(num_poses=60, landmarks_min=10, landmarks_max=20, sightings=3)
    lay = generate_layouts(4, cfg, onto, torch.Generator().manual_seed(0))
    base = generate_layouts(4, WorldConfig(num_poses=60, landmarks_min=10, landmarks_max=20), onto,
                            torch.Generator().manual_seed(0))
    N = base[K.NODE_CLASS].shape[-1]
    assert torch.equal(lay[K.NODE_CLASS][:, :N], base[K.NODE_CLASS])  # the paper's map, then the sightings
    sight = lay[K.NODE_CLASS][:, N:]
    assert {onto.classes[c] for c in sight.flatten().tolist()} <= set(onto.targets)
    src, dst = lay[K.EDGE_INDEX][0].unbind(0)
    for s in range(3):  # seen from the poses that see a furniture landmark its class may spawn near
        poses = dst[(src == N + s) & lay[K.EDGE_MASK][0]]
        hosts = {int(a) for a, b in zip(*base[K.EDGE_INDEX][0]) if int(b) in set(poses.tolist()) and a >= 60}
        assert len(poses) >= 1 and any(onto.allowed[sight[0, s], base[K.NODE_CLASS][0, h]] for h in hosts)
    env = SemanticMapEnv(batch_size=64, env_id=[0, 1, 2, 3], seed=0, privileged=True, world=cfg, fresh_layouts=True)
    td = env.reset()  # (fresh layouts: the sightings drawn anew with every map)
    cls, edges = td[K.NODE_CLASS], env.visibility_edges
    known = cls.gather(1, edges["lm_src"]) == td[K.TARGET][:, None]  # edges of a sighting of the episode's target
    assert bool(known.any())
    p = td[K.ORACLE_PROB].gather(1, edges["lm_dst"])[known & edges["lm_edge_mask"]]
    assert bool((p >= 0.8 - 1e-6).all())


# ----------------------------------------------------------------------- (5) query --json
def test_query_json_schema(bedroom, capsys):
    assert query_main(["--map", str(bedroom), "--target", "pillow", "--top", "3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["schema"] == JSON_SCHEMA == "keys_rl.query/1"
    assert set(out) == {"schema", "map", "target", "target_status", "policy", "meaning", "instance_stays",
                        "known_instance", "poses"}
    assert out["known_instance"] is True and out["instance_stays"] == 0.8 and len(out["poses"]) == 3
    for row in out["poses"]:
        assert set(row) == {"rank", "pose", "index", "position", "probability", "known_instance", "room",
                            "landmarks", "logit"}
        assert len(row["position"]) == 3 and all(isinstance(x, float) for x in row["position"])
        assert 0.0 <= row["probability"] <= 1.0
        for lm in row["landmarks"]:
            assert set(lm) == {"id", "class", "position", "known_instance"}
            assert lm["known_instance"] == (lm["class"] == "pillow")
    assert out["poses"][0]["known_instance"] and not out["poses"][1]["known_instance"]
    assert [lm["class"] for lm in out["poses"][0]["landmarks"]] == ["pillow"]
