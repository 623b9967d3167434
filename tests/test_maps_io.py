"""The keys_rl.map format: loading, validation errors, conversions, round trips through the env."""

import json
import math
import random
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.errors import KeysRLError
from keys_rl.world import (MapFormatError, Ontology, from_generated, from_networkx, load_map, load_vectors, save_map,
                           WorldConfig, environment)

ROOT = Path(__file__).resolve().parent.parent
APARTMENT = ROOT / "examples" / "apartment.json"
GENERATED = ROOT / "examples" / "generated_env0.json"
MAP_KEYS = (K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK)


@pytest.fixture(scope="module")
def onto():
    return Ontology.load("paper")


@pytest.fixture(scope="module")
def env0(onto):
    layouts, _ = environment(0, WorldConfig(), onto)
    return layouts


def small():
    """A valid 3-pose, 2-landmark map: a-b length from positions (5.0), b-c given (2.5)."""
    return {
        "format": "keys_rl.map",
        "version": 1,
        "poses": [
            {"id": "a", "position": [0, 0], "room": "kitchen"},
            {"id": "b", "position": [3, 4], "room": "kitchen"},
            {"id": 7, "room": "office"},
        ],
        "landmarks": [{"id": "f", "class": "fridge", "position": [1, 1]}, {"id": "d", "class": "Desk"}],
        "edges": [{"source": "a", "target": "b"}, {"source": "b", "target": 7, "length": 2.5}],
        "visibility": [{"landmark": "f", "pose": "a"}, {"landmark": "f", "pose": "b"}, {"landmark": "d", "pose": 7}],
    }


def env_on(layout, monkeypatch=None, **kw):
    """A SemanticMapEnv that plays on ``layout`` (the spawn models of its ids are kept)."""
    return SemanticMapEnv(layouts=layout, **kw)


def edge_set(td, row=0):
    ei, em = td[K.EDGE_INDEX][row], td[K.EDGE_MASK][row]
    return sorted(map(tuple, ei[:, em].t().tolist()))


def undirected_edges(td, num_poses, row=0):
    """Pose-pose edges as unordered pairs, visibility edges as (landmark, pose), sorted."""
    return sorted(e if max(e) >= num_poses else tuple(sorted(e)) for e in edge_set(td, row))


# ------------------------------------------------------------------------ loading
def test_load_small_map(onto):
    m = load_map(small(), onto)
    assert m.pose_ids == ("a", "b", 7) and m.landmark_ids == ("f", "d")
    assert m.landmark_classes == ("fridge", "desk")  # "Desk" takes the ontology's spelling
    assert m.classes == onto.classes and m.extra_classes == ()
    assert m.pose_rooms == ("kitchen", "kitchen", "office") and m.rooms == ("kitchen", "office")
    assert torch.equal(m.edges, torch.tensor([[0, 1], [1, 2]]))
    assert torch.equal(m.visibility, torch.tensor([[0, 0, 1], [0, 1, 2]]))
    assert m.edge_lengths.tolist() == [5.0, 2.5]  # Euclidean from positions, then the given length
    assert m.pose_positions.shape == (3, 2) and torch.isnan(m.pose_positions[2]).all()
    assert m.landmark_positions[0].tolist() == [1.0, 1.0] and torch.isnan(m.landmark_positions[1]).all()
    assert m.pose_index(7) == 2 and m.landmark_index("d") == 1
    with pytest.raises(KeysRLError, match="no pose with id '7'"):
        m.pose_index("7")


def test_to_layout_matches_env_format(onto):
    m = load_map(small(), onto)
    td = m.to_layout()
    assert td.batch_size == (1,)
    assert td[K.NODE_CLASS].tolist() == [[0, 0, 0, onto.class_id("fridge"), onto.class_id("desk")]]
    assert td[K.POSE_MASK].tolist() == [[True, True, True, False, False]]
    assert td[K.NODE_MASK].all()
    # pose-pose edges first, then (landmark node, pose node)
    assert td[K.EDGE_INDEX][0].t().tolist() == [[0, 1], [1, 2], [3, 0], [3, 1], [4, 2]]
    assert td[K.EDGE_LENGTH][0].tolist() == [5.0, 2.5, 0.0, 0.0, 0.0]
    padded = m.to_layout(world_capacity=(9, 8))
    assert padded[K.NODE_CLASS].shape == (1, 9) and padded[K.EDGE_INDEX].shape == (1, 2, 8)
    assert not padded[K.NODE_MASK][0, 5:].any() and not padded[K.EDGE_MASK][0, 5:].any()
    assert (padded[K.EDGE_INDEX][0, :, 5:] == 0).all()
    with pytest.raises(KeysRLError, match="5 nodes and 2 \\+ 3 = 5 edges, but the capacity is 4 nodes"):
        m.to_layout(world_capacity=(4, 8))


def test_class_rules(onto):
    data = small()
    data["landmarks"] += [
        {"id": "t", "class": "tv"},
        {"id": "k", "class": "kitchen table"},
        {"id": "l1", "class": "lamp"},
        {"id": "l2", "class": "Lamp"},
        {"id": "p", "class": "bookcase"},
    ]
    m = load_map(data, onto)
    C = len(onto.classes)
    assert m.landmark_classes[2:] == ("TV", "kitchen-table", "lamp", "lamp", "bookcase")
    assert m.extra_classes == ("lamp", "bookcase") and m.classes[:C] == onto.classes
    assert m.landmark_class_ids.tolist()[2:] == [onto.class_id("TV"), onto.class_id("kitchen-table"), C, C, C + 1]
    assert m.class_id("KEYS") == onto.class_id("keys") and m.class_id("lamp") == C
    with pytest.raises(KeysRLError, match="with_classes"):
        m.class_id("scissors")
    m2 = m.with_classes(["scissors", "Lamp", "keys"])
    assert m2.classes == (*m.classes, "scissors") and m2.class_id("scissors") == C + 2
    assert torch.equal(m2.to_layout()[K.NODE_CLASS], m.to_layout()[K.NODE_CLASS])
    with pytest.raises(MapFormatError, match=r"landmarks\[4\] \(id 'l1'\), field 'class': expected a class of ontology 'paper'"):
        load_map(data, onto, allow_extra_classes=False)


# ------------------------------------------------------------ validation errors
def bad(mutate, onto, **kw):
    data = small()
    mutate(data)
    with pytest.raises(MapFormatError) as info:
        load_map(data, onto, **kw)
    return info.value


@pytest.mark.parametrize(
    "mutate, where, field, text",
    [
        (lambda d: d.pop("poses"), "the top level", "poses", "the field is missing"),
        (lambda d: d.pop("format"), "the top level", "format", "expected the string 'keys_rl.map'"),
        (lambda d: d["poses"][1].pop("id"), "poses[1]", "id", "the field is missing; expected an id"),
        (lambda d: d["landmarks"][0].pop("class"), "landmarks[0] (id 'f')", "class", "the field is missing"),
        (lambda d: d["edges"][1].pop("target"), "edges[1]", "target", "expected a pose id"),
        (lambda d: d["visibility"][2].pop("pose"), "visibility[2]", "pose", "expected a pose id"),
    ],
)
def test_error_missing_field(onto, mutate, where, field, text):
    err = bad(mutate, onto)
    assert f"{where}, field '{field}'" in str(err) and text in str(err)
    assert err.field == field and err.source == "<dict>"


def test_error_unknown_field(onto):
    err = bad(lambda d: d["poses"][0].update(postion=[1, 2]), onto)
    assert "poses[0] (id 'a'), field 'postion'" in str(err) and "Did you mean 'position'?" in str(err)
    err = bad(lambda d: d.update(landmark=[]), onto)
    assert "the top level, field 'landmark'" in str(err) and "Did you mean 'landmarks'?" in str(err)


def test_error_unknown_id_in_edges(onto):
    err = bad(lambda d: d["edges"][1].update(target="bb"), onto)
    assert str(err).startswith("<dict>: edges[1], field 'target': expected the id of a pose")
    assert "got the string 'bb'" in str(err) and "Closest pose ids: ['b']" in str(err)
    err = bad(lambda d: d["edges"][1].update(target="7"), onto)  # the pose id is the integer 7
    assert "There is a node with id 7: ids must match in type too" in str(err)
    err = bad(lambda d: d["edges"][0].update(target="f"), onto)  # a landmark
    assert "'f' is a landmark (landmarks[0])" in str(err) and "belong under 'visibility'" in str(err)


def test_error_unknown_id_in_visibility(onto):
    err = bad(lambda d: d["visibility"][0].update(landmark="fridge"), onto)
    assert "visibility[0], field 'landmark': expected the id of a landmark" in str(err)
    err = bad(lambda d: d["visibility"][1].update(pose="zzz"), onto)
    assert "visibility[1], field 'pose'" in str(err) and "No pose id is close to it" in str(err)
    err = bad(lambda d: d["visibility"][1].update(landmark="a"), onto)
    assert "'a' is a pose (poses[0])" in str(err)


@pytest.mark.parametrize(
    "mutate, text",
    [
        (lambda d: d["poses"][1].update(id="a"), "poses[1] (id 'a'), field 'id': expected an id that no other node has"),
        (lambda d: d["landmarks"][1].update(id="b"), "landmarks[1] (id 'b'), field 'id'"),
    ],
)
def test_error_duplicate_id(onto, mutate, text):
    err = bad(mutate, onto)
    assert text in str(err) and "has the same id" in str(err)


def test_error_duplicate_edges_and_self_loops(onto):
    err = bad(lambda d: d["edges"].append({"source": "b", "target": "a"}), onto)
    assert "edges[2]" in str(err) and "edges[0] joins the same poses" in str(err)
    err = bad(lambda d: d["edges"].append({"source": "a", "target": "a"}), onto)
    assert "edges[2], field 'target': expected two different poses" in str(err)
    err = bad(lambda d: d["visibility"].append({"landmark": "f", "pose": "a"}), onto)
    assert "visibility[3]" in str(err) and "visibility[0] has the same pair" in str(err)


def test_error_no_word_vector_names_closest_words(onto):
    wv = load_vectors()
    err = bad(lambda d: d["landmarks"][1].update({"class": "flibbertigibbet"}), onto)
    assert "landmarks[1] (id 'd'), field 'class': expected a class name with a word vector in the bundled" in str(err)
    try:
        wv.vector("flibbertigibbet")
    except KeysRLError as e:
        suggestions = e.suggestions
    assert suggestions and f"Closest known words: {', '.join(suggestions)}" in str(err)
    err = bad(lambda d: d["landmarks"][1].update({"class": "kitchen flibbertigibbet"}), onto)
    assert "Its token 'flibbertigibbet' has no vector. Closest known words:" in str(err)
    # the check uses the vocabulary it is given (here a table that lacks "desk")
    from keys_rl.world import WordVectors

    toy = WordVectors(["fridge", "table"], torch.eye(2), source="toy table")
    err = bad(lambda d: None, onto, vocab=toy)
    assert "word vector in the toy table, got the string 'desk'" in str(err)
    assert load_map(small(), onto, vocab=False).num_landmarks == 2  # vocab=False: no check


def test_error_no_poses(onto):
    err = bad(lambda d: d.update(poses=[]), onto)
    assert "field 'poses': expected at least one pose node" in str(err)


def test_error_non_finite_numbers(onto, tmp_path):
    err = bad(lambda d: d["poses"][1].update(position=[1.0, math.nan]), onto)
    assert "poses[1] (id 'b'), field 'position'" in str(err) and "NaN and infinities are not allowed" in str(err)
    err = bad(lambda d: d["edges"][1].update(length=math.inf), onto)
    assert "edges[1], field 'length'" in str(err) and "got the number inf" in str(err)
    # the json module parses NaN / Infinity literals; the validator refuses them
    text = json.dumps(small()).replace('"length": 2.5', '"length": Infinity').replace("[1, 1]", "[NaN, 1]")
    (tmp_path / "m.json").write_text(text)
    err = pytest.raises(MapFormatError, load_map, tmp_path / "m.json", onto).value
    assert str(err).startswith(f"{tmp_path / 'm.json'}: landmarks[0] (id 'f'), field 'position'")


@pytest.mark.parametrize(
    "mutate, text",
    [
        (lambda d: d["poses"][0].update(id=1.5), "poses[0], field 'id': expected an id: a non-empty string or an integer, got the number 1.5"),
        (lambda d: d["poses"][0].update(id=True), "got the boolean true"),
        (lambda d: d["poses"][0].update(position="1,2"), "field 'position': expected a position [x, y] or [x, y, z], got the string '1,2'"),
        (lambda d: d["poses"][0].update(position=[1, 2, 3, 4]), "got the array [1, 2, 3, 4]"),
        (lambda d: d["poses"][0].update(position=[1, "2"]), "expected 2 finite numbers"),
        (lambda d: d["poses"][1].update(position=[1, 2, 3]), "expected 2 coordinates like the first position (poses[0])"),
        (lambda d: d["edges"][1].update(length="3"), "edges[1], field 'length': expected a finite number, got the string '3'"),
        (lambda d: d["edges"][1].update(length=-1), "expected a length > 0"),
        (lambda d: d["landmarks"][0].update({"class": 7}), "field 'class': expected a class name"),
        (lambda d: d["landmarks"][0].update({"class": "<pose>"}), "'<pose>' is reserved for pose nodes"),
        (lambda d: d["poses"][2].update(room=5), "poses[2] (id 7), field 'room': expected a room name"),
        (lambda d: d.update(edges={"source": "a"}), "field 'edges': expected an array of edges objects"),
        (lambda d: d["visibility"].__setitem__(0, ["f", "a"]), "visibility[0]: expected an object with the fields ['landmark', 'pose']"),
        (lambda d: d.update(version="1"), "field 'version': expected the integer 1, got the string '1'"),
        (lambda d: d.update(version=2), "written by a newer keys_rl"),
        (lambda d: d.update(meta=[1]), "field 'meta': expected a JSON object or null"),
    ],
)
def test_error_wrong_types(onto, mutate, text):
    assert text in str(bad(mutate, onto))


def test_error_mixed_lengths(onto):
    # a-b has positions (length 5), b-c is given 2.5; a new edge to the position-less pose 7 has none
    err = bad(lambda d: d["edges"].append({"source": "a", "target": 7}), onto)
    assert "edges[2], field 'length': the field is missing" in str(err) and "It joins 'a' and 7, while e.g. edges[0] has length 5." in str(err)


def test_error_file_level(onto, tmp_path):
    err = pytest.raises(MapFormatError, load_map, tmp_path / "nope.json", onto).value
    assert "nope.json: the file: expected an existing keys_rl.map JSON file" in str(err)
    (tmp_path / "bad.json").write_text('{"format": "keys_rl.map",\n "version": 1\n "poses": []}')
    err = pytest.raises(MapFormatError, load_map, tmp_path / "bad.json", onto).value
    assert "line 3, column 2: expected valid JSON" in str(err)
    (tmp_path / "dup.json").write_text('{"format": "keys_rl.map", "version": 1, "poses": [{"id": 1, "id": 2}]}')
    err = pytest.raises(MapFormatError, load_map, tmp_path / "dup.json", onto).value
    assert "repeats the key 'id'" in str(err)
    # nothing is executed: a YAML/pickle-style payload is just not JSON
    (tmp_path / "y.json").write_text("!!python/object/apply:os.system ['echo pwned']")
    assert "expected valid JSON" in str(pytest.raises(MapFormatError, load_map, tmp_path / "y.json", onto).value)
    assert "the top level: expected a JSON object" in str(pytest.raises(MapFormatError, load_map, [1], onto).value)


# --------------------------------------------------------------- save and convert
def test_save_load_round_trip_is_exact(onto, tmp_path):
    m = load_map(APARTMENT, onto)
    for compact in (False, True):
        path = save_map(m, tmp_path / f"a{compact}.json", compact=compact)
        m2 = load_map(path, onto)
        assert m2.to_dict() == m.to_dict()
        assert torch.equal(m2.pose_positions, m.pose_positions) and torch.equal(m2.edge_lengths, m.edge_lengths)
    assert (tmp_path / "aTrue.json").stat().st_size < (tmp_path / "aFalse.json").stat().st_size
    assert json.loads(APARTMENT.read_text()) == m.to_dict()  # the shipped file is in canonical form


def test_networkx_round_trip(onto):
    nx = pytest.importorskip("networkx")
    m = load_map(small(), onto)
    G = m.to_networkx()
    assert G.nodes["f"] == {"kind": "landmark", "class": "fridge", "position": (1.0, 1.0)}
    assert G.nodes[7] == {"kind": "pose", "room": "office"}
    assert G.edges["a", "b"] == {"kind": "traversable", "length": 5.0} and G.edges["f", "b"]["kind"] == "visibility"
    m2 = from_networkx(G, onto)
    assert m2.to_dict()["poses"] == m.to_dict()["poses"] and m2.landmark_classes == m.landmark_classes
    assert undirected_edges(m2.to_layout(), 3) == undirected_edges(m.to_layout(), 3)
    assert m2.edge_lengths.tolist() == m.edge_lengths.tolist()
    # kind inferred from "class"; numpy positions; direction ignored; extra attributes ignored
    import numpy as np

    H = nx.DiGraph(name="h")
    H.add_node(0, position=np.array([0.0, 0.0], dtype=np.float32), label="start")
    H.add_node(1, position=(1.0, 0.0))
    H.add_node("sofa-1", **{"class": "sofa"})
    H.add_edge(1, 0, weight=3)
    H.add_edge(1, "sofa-1")
    h = from_networkx(H, onto)
    assert h.name == "h" and h.pose_ids == (0, 1) and h.landmark_ids == ("sofa-1",)
    assert h.edge_lengths.tolist() == [1.0] and h.visibility.tolist() == [[0], [1]]
    H.add_node("bed-1", **{"class": "bed"})
    H.add_edge("bed-1", "sofa-1")
    with pytest.raises(MapFormatError, match="edge \\('bed-1', 'sofa-1'\\): expected a pose–pose or landmark–pose edge"):
        from_networkx(H, onto)


# ------------------------------------------------------------------ the examples
def test_apartment_example(onto):
    m = load_map(APARTMENT, onto)
    assert 25 <= m.num_poses <= 40 and 15 <= m.num_landmarks <= 25
    assert set(m.rooms) == set(onto.rooms) and m.extra_classes == ()
    assert set(m.landmark_classes) <= set(onto.furniture)
    assert m.pose_positions is not None and not torch.isnan(m.pose_positions).any()
    # the hand-written lengths are the rounded distances between the poses
    a, b = m.edges
    assert torch.allclose(m.edge_lengths, (m.pose_positions[a] - m.pose_positions[b]).norm(dim=1), atol=0.006)
    assert set(m.visibility[0].tolist()) == set(range(m.num_landmarks))  # every landmark is seen


def test_apartment_runs_in_env(onto, monkeypatch):
    m = load_map(APARTMENT, onto)
    world = WorldConfig(num_poses=m.num_poses, landmarks_min=1, landmarks_max=m.num_landmarks)
    env = env_on(m.to_layout(world_capacity=world), monkeypatch, batch_size=6, world=world, ontology=onto,
                 privileged=True, seed=0)
    check_env_specs(env)
    td = env.reset()
    cls = td[K.NODE_CLASS][0, m.num_poses: m.num_nodes]
    for b in range(6):  # oracle_prob > 0 exactly on poses that see furniture allowed for the target
        allowed = onto.allowed[int(td[K.TARGET][b])][cls]
        sees = torch.zeros(td[K.NODE_CLASS].shape[1], dtype=torch.bool)
        sees[m.visibility[1, allowed[m.visibility[0]]]] = True
        assert torch.equal(td[K.ORACLE_PROB][b] > 0, sees)


def test_generated_example_is_environment_0(onto, env0):
    m = load_map(GENERATED, onto)
    assert GENERATED.stat().st_size < 1_000_000
    assert m.edge_lengths is None and m.meta["env_id"] == 0
    td = m.to_layout(world_capacity=WorldConfig())
    for key in MAP_KEYS:
        assert torch.equal(td[key], env0[key]), key
    assert m.pose_rooms == tuple(onto.rooms[r] for r in env0[K.ROOM][0].tolist())


def test_generator_round_trip_gives_identical_env_observations(onto, env0, tmp_path, monkeypatch):
    """environment(0) -> SemanticMap -> JSON (edges shuffled) -> load -> env: same observations."""
    m = from_generated(env0, onto)
    assert m.num_poses == 1000 and m.extra_classes == ()
    save_map(m, tmp_path / "env0.json")
    exact = load_map(tmp_path / "env0.json", onto).to_layout(world_capacity=WorldConfig())
    for key in MAP_KEYS:
        assert torch.equal(exact[key], env0[key]), key
    data = json.loads((tmp_path / "env0.json").read_text())
    rng = random.Random(0)
    rng.shuffle(data["edges"])
    rng.shuffle(data["visibility"])
    for e in data["edges"][::2]:
        e["source"], e["target"] = e["target"], e["source"]
    (tmp_path / "shuffled.json").write_text(json.dumps(data))
    shuffled = load_map(tmp_path / "shuffled.json", onto).to_layout(world_capacity=WorldConfig())
    assert torch.equal(shuffled[K.NODE_CLASS], env0[K.NODE_CLASS])
    assert not torch.equal(shuffled[K.EDGE_INDEX], env0[K.EDGE_INDEX])
    assert undirected_edges(shuffled, 1000) == undirected_edges(env0, 1000)

    ref = SemanticMapEnv(batch_size=4, env_id=0, ontology=onto, privileged=True, seed=3)
    env = env_on(shuffled, monkeypatch, batch_size=4, env_id=0, ontology=onto, privileged=True, seed=3)
    a, b = ref.reset(), env.reset()
    torch.manual_seed(0)
    for _ in range(6):
        for key in (K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.TARGET, K.ACTION_MASK, K.GOAL_COUNT):
            assert torch.equal(a[key], b[key]), key
        assert torch.allclose(a[K.ORACLE_PROB], b[K.ORACLE_PROB], atol=1e-6)
        assert torch.equal(a[K.ORACLE_PAPER], b[K.ORACLE_PAPER])
        assert torch.equal(ref._state["found"], env._state["found"])
        action = a.select(K.ACTION_MASK).clone()
        action.set(K.ACTION, torch.distributions.Categorical(probs=a[K.ORACLE_PROB] + 1e-3 * a[K.ACTION_MASK]).sample())
        ra, rb = ref.step(action.clone())["next"], env.step(action.clone())["next"]
        assert torch.equal(ra[K.REWARD], rb[K.REWARD]) and torch.equal(ra[K.DONE], rb[K.DONE])
        if ra[K.DONE].all():
            break
        a, b = ra, rb


def test_from_generated_small_batch(onto, tiny_world):
    from keys_rl.world import generate_layouts

    cfg = WorldConfig(**tiny_world)
    layouts = generate_layouts(3, cfg, onto, torch.Generator().manual_seed(1))
    with pytest.raises(KeysRLError, match="Pass layouts\\[i\\]"):
        from_generated(layouts, onto)
    for i in range(3):
        m = from_generated(layouts[i], onto)
        td = m.to_layout(world_capacity=cfg)
        assert all(torch.equal(td[key][0], layouts[key][i]) for key in MAP_KEYS)
        assert m.landmark_ids[0] == cfg.num_poses  # ids are the layout's node indices


def test_cli_validate_and_error_exit(tmp_path):
    run = lambda *a: subprocess.run([sys.executable, "-m", "keys_rl.maps_io", *a], capture_output=True, text=True, cwd=ROOT)  # noqa: E731
    ok = run("validate", str(APARTMENT))
    assert ok.returncode == 0 and "valid" in ok.stdout and "poses=32" in ok.stdout
    data = json.loads(APARTMENT.read_text())
    data["landmarks"][0]["class"] = "sofabed"
    (tmp_path / "x.json").write_text(json.dumps(data))
    err = run("validate", str(tmp_path / "x.json"))
    assert err.returncode == 2 and "Traceback" not in err.stderr
    assert "landmarks[0] (id 'sofa'), field 'class'" in " ".join(err.stderr.split())
