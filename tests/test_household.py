"""The household world (conf/ontology/household.yaml), its held-out folds, and houses built of it."""

import pytest
import torch

from keys_rl import keys as K
from keys_rl.world import Ontology, OntologyError, SpawnSampler, WorldConfig, class_vectors, environment, load_vectors

SEGMENTER_LABELS = {"sink", "toilet", "bathtub", "lamp", "coat rack", "shoe rack", "bookcase", "shower", "mirror"}


def test_household_sizes_and_segmenter_labels():
    onto = Ontology.load("household")
    assert len(onto.rooms) >= 8 and {"bathroom", "hall", "laundry"} <= set(onto.rooms)
    assert len(onto.furniture) >= 40 and SEGMENTER_LABELS <= set(onto.furniture)
    assert len(onto.targets) >= 200 and not onto.unseen_targets
    # every piece of furniture is a place where some object may be found
    used = {f for fs in onto.targets.values() for f in fs}
    assert used == set(onto.furniture)


def test_every_household_word_has_a_bundled_vector():
    onto = Ontology.load("household")
    bundled = load_vectors()
    missing = [c for c in (*onto.rooms, *onto.classes[1:]) if c not in bundled]
    assert missing == []
    table = class_vectors(list(onto.classes))
    assert table.shape == (len(onto.classes), 50) and bool(table[1:].norm(dim=1).gt(0).all())


def test_folds_partition_the_objects():
    base = Ontology.load("household")
    folds = [Ontology.load(f"household@fold{k}of5") for k in range(5)]
    held = [set(f.unseen_targets) for f in folds]
    assert set().union(*held) == set(base.targets) and sum(map(len, held)) == len(base.targets)
    assert max(map(len, held)) - min(map(len, held)) <= 1
    for f, h in zip(folds, held):
        assert set(f.targets) == set(base.targets) - h and f.furniture == base.furniture
        assert all(f.unseen_targets[t] == base.targets[t] for t in h)  # the same spawn rules
    assert Ontology.load("household@fold2of5").name == "household@fold2of5"
    # the assignment depends on the names only, not on the file's order
    shuffled = Ontology.from_dict({"rooms": dict(zip(base.rooms, base.room_furniture)),
                                   "targets": dict(reversed(list(base.targets.items())))})
    assert set(shuffled.held_out_fold(2, 5).unseen_targets) == held[2]


@pytest.mark.parametrize("spec", ["household@fold5of5", "household@fold0of1", "household@fold-1of5"])
def test_bad_fold_is_refused(spec):
    with pytest.raises(OntologyError, match="fold"):
        Ontology.load(spec)


def test_household_houses_hold_targets_of_both_sets():
    onto = Ontology.load("household@fold0of5")
    world = WorldConfig(num_poses=250, landmarks_min=25, landmarks_max=125)
    layouts, models = environment(list(range(1000, 1008)), world, onto)
    assert layouts[K.NODE_CLASS].max() <= len(onto.furniture)  # landmarks are furniture, never objects
    for which in ("seen", "unseen"):
        sampler = SpawnSampler(models, onto.target_ids(which), which, layouts)
        choice, spawned, prob = sampler.draw(torch.Generator().manual_seed(0), torch.arange(8), layouts)
        assert bool(spawned.any(1).all()) and bool((prob[spawned] > 0).all())
