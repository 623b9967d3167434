import pytest
import yaml

from keys_rl.world import POSE_TOKEN, Ontology, OntologyError, as_ontology


def paper_dict():
    return yaml.safe_load(open("conf/ontology/paper.yaml"))


def test_paper_ontology_matches_the_paper():
    onto = Ontology.load("paper")
    assert onto.rooms == ("kitchen", "bedroom", "living room", "office")
    assert len(onto.furniture) == 17  # 20 room entries, cabinet and chair appear twice
    assert len(onto.targets) == 20 and len(onto.unseen_targets) >= 18
    assert onto.targets["keys"] == ("bedside", "desk", "sofa", "armchair", "TV")
    assert onto.classes[0] == POSE_TOKEN
    # every target may spawn only near its listed furniture
    fridge, keys = onto.class_id("fridge"), onto.class_id("keys")
    assert not onto.allowed[keys, fridge] and onto.allowed[onto.class_id("milk"), fridge]
    table, counts = onto.room_table
    assert counts.tolist() == [8, 5, 4, 3]
    assert onto.classes[table[2, 0]] == "sofa"


def test_unknown_furniture_names_file_and_entry(tmp_path):
    d = paper_dict()
    d["targets"]["keys"] = ["bedside", "sofaa"]
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    with pytest.raises(OntologyError) as e:
        Ontology.load(path)
    msg = str(e.value)
    assert str(path) in msg and "targets.keys" in msg and "sofaa" in msg and "sofa" in msg


@pytest.mark.parametrize(
    "mutate, needle",
    [
        (lambda d: d.pop("rooms"), "rooms"),
        (lambda d: d["rooms"].__setitem__("office", []), "rooms.office"),
        (lambda d: d["unseen_targets"].__setitem__("keys", ["sofa"]), "both"),
        (lambda d: d["targets"].__setitem__("fridge", ["sofa"]), "furniture class"),
        (lambda d: d.__setitem__("rooms_typo", {}), "rooms_typo"),
        (lambda d: d["rooms"].__setitem__("office", ["desk", "desk"]), "duplicate"),
    ],
)
def test_malformed_ontology_errors(mutate, needle):
    d = paper_dict()
    mutate(d)
    with pytest.raises(OntologyError, match=needle):
        Ontology.from_dict(d, source="x.yaml")


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(OntologyError, match="does not exist"):
        Ontology.load("no_such_ontology")
    bad = tmp_path / "broken.yaml"
    bad.write_text("rooms: [unclosed")
    with pytest.raises(OntologyError, match="not valid YAML"):
        Ontology.load(bad)


def test_a_file_is_parsed_once_until_it_changes(tmp_path):
    import os

    assert Ontology.load("paper") is Ontology.load("paper")  # every env of a run loads it: parsed once
    path = tmp_path / "mine.yaml"
    path.write_text("name: mine\nrooms:\n  kitchen: [table, fridge]\ntargets:\n  milk: [fridge]\n")
    first = Ontology.load(path)
    assert Ontology.load(path) is first
    path.write_text("name: mine\nrooms:\n  kitchen: [table, fridge]\ntargets:\n  milk: [fridge, table]\n")
    os.utime(path, ns=(first_ns := path.stat().st_mtime_ns + 10**9, first_ns))  # a later mtime, as an edit gives
    second = Ontology.load(path)
    assert second is not first and second.targets["milk"] == ("fridge", "table")
    assert first.targets["milk"] == ("fridge",)


def test_as_ontology_takes_an_ontology_a_name_or_a_path(tmp_path):
    paper = Ontology.load("paper")
    mine = Ontology.from_dict({"name": "mine", "rooms": {"kitchen": ["fridge"]}, "targets": {"milk": ["fridge"]}})
    assert as_ontology(mine) is mine and as_ontology(paper) is paper
    assert as_ontology("paper") is paper and as_ontology(None) is paper
    path = tmp_path / "mine.yaml"
    path.write_text(yaml.safe_dump({"name": "mine", "rooms": {"kitchen": ["fridge"]}, "targets": {"milk": ["fridge"]}}))
    assert as_ontology(path).targets == mine.targets and as_ontology(str(path)) is as_ontology(path)
    with pytest.raises(OntologyError, match="does not exist"):
        as_ontology("no_such_ontology")
