"""Plausibility of map answers (keys_rl.world.plausibility, ``query --all-targets``) and the shipped generalist."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from keys_rl.errors import KeysRLError
from keys_rl.query import DEFAULT_CHECKPOINT, main as query_main, plausibility_of, query
from keys_rl.world import Ontology, format_plausibility, load_map, plausibility, plausible_poses

ROOT = Path(__file__).resolve().parent.parent
APARTMENT = ROOT / "examples" / "apartment.json"


@pytest.fixture(scope="module")
def onto():
    return Ontology.load("paper")


@pytest.fixture(scope="module")
def flat(onto):
    """Four poses in a row; a fridge seen from a, a sofa from b, a lamp (extra class) from c, a bed from d."""
    return load_map({
        "format": "keys_rl.map", "version": 1,
        "poses": [{"id": p} for p in "abcd"],
        "landmarks": [{"id": "F", "class": "fridge"}, {"id": "S", "class": "sofa"}, {"id": "L", "class": "lamp"},
                      {"id": "B", "class": "bed"}],
        "edges": [{"source": "a", "target": "b"}, {"source": "b", "target": "c"}, {"source": "c", "target": "d"}],
        "visibility": [{"landmark": "F", "pose": "a"}, {"landmark": "S", "pose": "b"}, {"landmark": "L", "pose": "c"},
                       {"landmark": "B", "pose": "d"}],
    }, onto)


def test_plausible_poses(flat, onto):
    assert plausible_poses(flat, onto, "milk").tolist() == [True, False, False, False]
    assert plausible_poses(flat, onto, "pillow").tolist() == [False, True, False, True]  # bed, sofa
    assert plausible_poses(flat, onto, "keys").tolist() == [False, True, False, False]  # sofa; the lamp never counts
    assert plausible_poses(flat, onto, "blanket").tolist() == [False, True, False, True]  # an unseen target
    assert not plausible_poses(flat, onto, "knife").any()  # no table, benchtop or drawers on this map
    with pytest.raises(KeysRLError, match="no target of ontology"):
        plausible_poses(flat, onto, "fridge")


def test_hit_rates_of_a_known_ranking(flat, onto):
    """Every target ranks c (the lamp) first, then d (the bed), then a, then b."""
    r = plausibility(flat, onto, lambda t: torch.tensor([2, 3, 0, 1]), k=(1, 3))
    hits = {t: v["hits"] for t, v in r["targets"].items()}
    assert all(not h["1"] for h in hits.values())  # c sees only the lamp: plausible for nothing
    assert hits["pillow"]["3"] and hits["milk"]["3"] and hits["t-shirt"]["3"]  # d (bed), a (fridge)
    assert not hits["keys"]["3"] and not hits["remote"]["3"]  # sofa only at b, ranked 4th
    assert r["targets"]["pillow"]["top"] == ["c", "d", "a"] and r["targets"]["pillow"]["plausible_poses"] == 2
    applicable = [t for t in onto.targets if t in r["targets"]]
    assert r["rates"]["training"] == {"targets": len(applicable), "top1": 0.0,
                                      "top3": sum(hits[t]["3"] for t in applicable) / len(applicable)}
    assert "knife" in r["not_applicable"] and "knife" not in r["targets"]
    assert r["rates"]["unseen"]["targets"] == len([t for t in onto.unseen_targets if t in r["targets"]])
    best = plausibility(flat, onto, lambda t: torch.argsort(~plausible_poses(flat, onto, t), stable=True))
    assert best["rates"]["training"]["top1"] == best["rates"]["unseen"]["top1"] == 1.0
    text = format_plausibility(r, "flat")
    assert text.startswith("flat") and "training targets" in text and "not applicable" in text
    with pytest.raises(KeysRLError, match="cut-offs"):
        plausibility(flat, onto, lambda t: torch.arange(4), k=(0,))


def test_oracle_is_always_plausible_and_learned_rankings_are_query_orders(onto):
    r = plausibility_of(APARTMENT, "oracle")
    assert r["rates"]["training"]["top1"] == r["rates"]["unseen"]["top1"] == 1.0
    m = load_map(APARTMENT, onto)
    learned = plausibility_of(APARTMENT, DEFAULT_CHECKPOINT)
    for t, row in learned["targets"].items():
        order = query(m, t, DEFAULT_CHECKPOINT).order()
        assert row["top"] == [m.pose_ids[i] for i in order[:3].tolist()]
        assert row["hits"]["1"] == bool(plausible_poses(m, onto, t)[order[0]])


def test_a_checkpoint_is_read_once_per_call(monkeypatch):
    """plausibility_of and query read the checkpoint file once (plausibility_of read it twice)."""
    reads = []
    real = torch.load
    monkeypatch.setattr(torch, "load", lambda *a, **kw: reads.append(a[0]) or real(*a, **kw))
    plausibility_of(APARTMENT, DEFAULT_CHECKPOINT)
    assert len(reads) == 1
    query(APARTMENT, "keys", DEFAULT_CHECKPOINT)
    assert len(reads) == 2


def test_shipped_generalist_answers_plausibly_on_the_apartment():
    """The shipped checkpoint (never trained on this map) keeps the figures of docs/real_maps_slam.md:
    every training target's first pose is plausible; 13 of 18 unseen classes (the aim of 0.8 is not met)."""
    rates = plausibility_of(APARTMENT)["rates"]
    assert rates["training"]["targets"] == 20 and rates["unseen"]["targets"] == 18
    assert rates["training"]["top1"] >= 0.95 and rates["unseen"]["top1"] >= 0.7, rates


def test_cli_all_targets_and_default_checkpoint(capsys):
    assert query_main(["--map", str(APARTMENT), "--all-targets", "--policy", "oracle"]) == 0
    out = capsys.readouterr().out
    assert "training targets (20): top-1 1.000  top-3 1.000" in out and "unseen targets (18)" in out
    assert query_main(["--map", str(APARTMENT), "--all-targets", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["rates"]) == {"training", "unseen"} and len(report["targets"]) == 38
    assert query_main(["--map", str(APARTMENT), "--target", "keys", "--top", "1"]) == 0  # no policy: the generalist
    assert f"policy {DEFAULT_CHECKPOINT}" in capsys.readouterr().out
    for args in ([], ["--target", "keys", "--all-targets"]):
        with pytest.raises(SystemExit) as exit_:
            query_main(["--map", str(APARTMENT), *args])
        assert exit_.value.code == 2 and "--target WORD or --all-targets" in capsys.readouterr().err
