"""Evaluation and queries on a user's ontology: the policy's class table is matched to it by class name.

A checkpoint trained on ``paper`` is evaluated on ontologies that add unseen targets and furniture
and reorder the classes: for every class both know, the policy's scores are the same; new classes
get vectors from the checkpoint's vocabulary; a class without a vector is refused by name;
training-time loads (pre-trained init, resume) stay strict.
"""

import json
from pathlib import Path

import pytest
import torch
import yaml
from omegaconf import OmegaConf

from conftest import TINY_WORLD, run_evaluate_cli

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.store.checkpoint import CheckpointMismatchError, load_policy, load_weights, match_policy_classes, save_checkpoint
from keys_rl.errors import KeysRLError
from keys_rl.evaluate import evaluate, load_policy_checkpoint
from keys_rl.nn import GCNPolicyNet, build_actor, policy_net
from keys_rl.query import query
from keys_rl.store.resume import load_snapshot, save_snapshot
from keys_rl.config_keys import config_diff
from keys_rl.world import Ontology, class_vectors, load_map

ROOT = Path(__file__).resolve().parent.parent
MINE = ROOT / "examples" / "ontologies" / "mine.yaml"
MODEL = {"name": "gcn", "gcn_channels": [16], "mlp_channels": [16, 8], "target_bias": False}
IN_KEYS = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET, K.ACTION_MASK)


def _paper_dict() -> dict:
    return yaml.safe_load((ROOT / "conf" / "ontology" / "paper.yaml").read_text())


def _reordered(new_furniture=("bookcase",), new_targets=("passport", "headphones")) -> Ontology:
    """The paper ontology with every list reversed (rooms, their furniture, targets), new furniture in the
    office and new unseen targets near it: almost every class id differs from paper's."""
    d = _paper_dict()
    rooms = {room: list(reversed(items)) for room, items in reversed(list(d["rooms"].items()))}
    rooms["office"] = [*new_furniture, *rooms["office"]]
    unseen = dict(reversed(list(d["unseen_targets"].items())))
    unseen.update({t: ["desk", *new_furniture] for t in new_targets})
    return Ontology.from_dict({"name": "mine", "rooms": rooms, "targets": dict(reversed(list(d["targets"].items()))),
                               "unseen_targets": unseen})


@pytest.fixture(scope="module")
def paper():
    return Ontology.load("paper")


@pytest.fixture(scope="module")
def ckpt(paper, tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "policy.pt"
    return save_checkpoint(path, build_actor(MODEL, None, paper), model_cfg=MODEL, vocab_cfg=None, ontology=paper)


def _logits(actor, td):
    return policy_net(actor)(*(td[k] for k in IN_KEYS))


@pytest.mark.parametrize("new", [True, False], ids=["extended", "reordered"])
def test_shared_classes_score_the_same_under_a_reordered_ontology(paper, ckpt, new):
    """Same maps and targets written in the other ontology's class ids: the matched policy gives the same logits
    (the old code refused the ontology: 'first difference at class id 1')."""
    mine = _reordered() if new else _reordered(new_furniture=(), new_targets=())
    assert mine.classes != paper.classes and set(paper.classes) <= set(mine.classes)
    original, matched = load_policy(ckpt), load_policy_checkpoint(ckpt, ontology=mine)
    assert matched.new_classes == (("bookcase", "passport", "headphones") if new else ())
    to_mine = torch.tensor([mine.class_id(c) for c in paper.classes])
    td = SemanticMapEnv(batch_size=6, seed=0, world=TINY_WORLD).reset()
    for targets in (td[K.TARGET], paper.target_ids("unseen")[:6]):  # training targets, then paper's unseen ones
        td[K.TARGET] = targets
        theirs = td.clone()
        theirs[K.NODE_CLASS], theirs[K.TARGET] = to_mine[td[K.NODE_CLASS]], to_mine[td[K.TARGET]]
        mask = td[K.ACTION_MASK]
        a, b = _logits(original, td), _logits(matched, theirs)
        torch.testing.assert_close(b[mask], a[mask], rtol=1e-5, atol=1e-5)
        if not new:  # the checkpoint's table in its own order would read other words for these ids
            assert not torch.allclose(_logits(original, theirs)[mask], a[mask], rtol=1e-3, atol=1e-3)


def test_known_rows_are_bit_exact_and_new_rows_come_from_the_vocabulary(paper, ckpt):
    mine = _reordered()
    stored = policy_net(load_policy(ckpt)).class_vectors
    table = policy_net(load_policy_checkpoint(ckpt, ontology=mine)).class_vectors
    for name in paper.classes:
        assert torch.equal(table[mine.class_id(name)], stored[paper.class_id(name)]), name
    new = [mine.class_id(c) for c in ("bookcase", "passport", "headphones")]
    torch.testing.assert_close(table[new], class_vectors(["bookcase", "passport", "headphones"]))


def test_new_targets_and_furniture_read_like_a_table_built_for_the_ontology(ckpt):
    """A map with the new furniture and a new target: the logits of a network built on the ontology's own table."""
    mine = _reordered()
    matched = load_policy_checkpoint(ckpt, ontology=mine)
    ref = GCNPolicyNet(class_vectors(list(mine.classes)), MODEL["gcn_channels"], MODEL["mlp_channels"])
    ref.load_state_dict({k: v for k, v in policy_net(matched).state_dict().items() if k != "class_vectors"},
                        strict=False)
    td = SemanticMapEnv(batch_size=4, seed=1, ontology=mine, world=TINY_WORLD).reset()
    lm = td[K.NODE_MASK] & ~td[K.POSE_MASK]
    td[K.NODE_CLASS] = torch.where(lm & (torch.rand(lm.shape) < 0.3), mine.class_id("bookcase"), td[K.NODE_CLASS])
    td[K.TARGET] = torch.tensor([mine.class_id(t) for t in ("passport", "headphones", "wallet", "keys")])
    torch.testing.assert_close(_logits(matched, td)[td[K.ACTION_MASK]],
                               ref(*(td[k] for k in IN_KEYS))[td[K.ACTION_MASK]], rtol=1e-4, atol=1e-5)


def test_evaluate_on_the_example_ontology_names_the_new_classes(tiny_world, tmp_path):
    """examples/ontologies/mine.yaml (docs/ontologies.md) with the shipped generalist, through the CLI."""
    proc = run_evaluate_cli("policy=keys_rl/data/generalist.pt", f"env.ontology={MINE}",
                            "eval.env_set=unseen_classes", "env.unseen_ids.count=5", tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["new_classes"] == ["bookcase", "passport", "toaster"]
    assert set(m["per_class"]) <= set(Ontology.load(MINE).unseen_targets)
    assert "passport" in m["per_class"] and m["episodes"] == 40
    assert "classes new to the checkpoint" in proc.stdout and "'passport'" in proc.stdout


def test_baselines_and_the_training_ontology_report_no_new_classes(tiny_world, ckpt):
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    cfg.world = OmegaConf.merge(cfg.world, tiny_world)
    assert "new_classes" not in evaluate(str(ckpt), cfg, "train", 20, batch_size=20, progress=False)
    cfg.ontology = str(MINE)
    assert "new_classes" not in evaluate("oracle", cfg, "unseen_classes", 20, batch_size=20, progress=False)


@pytest.mark.parametrize("given", ["path", "actor"])
def test_evaluate_matches_the_class_table_once(tiny_world, ckpt, monkeypatch, given):
    """A checkpoint path or an actor passed in: one match to the env's ontology (it was matched twice)."""
    import keys_rl.evaluate.run as evaluate_module

    calls = []
    monkeypatch.setattr(evaluate_module, "match_policy_classes",
                        lambda policy, classes, vocab=None: calls.append(len(classes)) or match_policy_classes(
                            policy, classes, vocab))
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    cfg.world, cfg.ontology = OmegaConf.merge(cfg.world, tiny_world), str(MINE)
    m = evaluate(str(ckpt) if given == "path" else load_policy(ckpt), cfg, "unseen_classes", 20, batch_size=20,
                 progress=False)
    assert calls == [len(Ontology.load(MINE).classes)] and "passport" in m["new_classes"]


def test_a_class_without_a_vector_is_refused_by_name(tiny_world, ckpt, tmp_path):
    d = _paper_dict()
    d["rooms"]["office"].append("zorblaxshelf")
    d["unseen_targets"].update({"flibbertigibbet": ["desk"], "passport": ["zorblaxshelf"]})
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(d))
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    cfg.world, cfg.ontology = OmegaConf.merge(cfg.world, tiny_world), str(path)
    with pytest.raises(KeysRLError) as err:
        evaluate(str(ckpt), cfg, "unseen_classes", 20, batch_size=20, progress=False)
    msg = str(err.value)
    assert "['zorblaxshelf', 'flibbertigibbet']" in msg and "no word vector" in msg and "Closest known words" in msg
    assert "passport" not in msg.split("Closest")[0]  # embeddable classes are not blamed
    assert "Fix: rename those classes" in msg
    proc = run_evaluate_cli(f"policy={ckpt}", f"env.ontology={path}", "eval.env_set=unseen_classes", tmp_path=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "'flibbertigibbet'" in proc.stderr


def test_a_missing_vector_file_names_the_new_classes_and_the_option(paper, tmp_path):
    vec = tmp_path / "tiny.vec"
    words = sorted({w for c in paper.classes[1:] for w in c.lower().replace("-", " ").split()} | {"passport", "table"})
    rows = [f"{w} {' '.join(str((i * 7 + j) % 5 - 2) for j in range(4))}\n" for i, w in enumerate(words)]
    vec.write_text("".join(rows))
    vocab = {"source": "fasttext", "path": str(vec), "preprocess": "raw", "cache_dir": str(tmp_path / "cache")}
    path = save_checkpoint(tmp_path / "p.pt", build_actor(MODEL, vocab, paper), model_cfg=MODEL, vocab_cfg=vocab,
                           ontology=paper)
    moved = tmp_path / "moved.vec"
    vec.rename(moved)
    mine = Ontology.from_dict({**_paper_dict(), "unseen_targets": {"passport": ["desk"]}})
    load_policy_checkpoint(path, ontology=paper)  # known classes need no file
    with pytest.raises(KeysRLError, match=r"\['passport'\].*eval\.vectors=FILE"):
        load_policy_checkpoint(path, ontology=mine)
    assert load_policy_checkpoint(path, ontology=mine, vectors=str(moved)).new_classes == ("passport",)


def test_query_matches_by_name_too(paper, ckpt):
    """keys_rl.query on a map of the reordered ontology scores a shared target as on the paper ontology."""
    mine = _reordered()
    a = query(load_map(ROOT / "examples" / "apartment.json", paper), "keys", str(ckpt))
    b = query(load_map(ROOT / "examples" / "apartment.json", mine), "keys", str(ckpt), ontology=mine)
    torch.testing.assert_close(b.logits, a.logits, rtol=1e-5, atol=1e-5)
    assert query(load_map(ROOT / "examples" / "apartment.json", mine), "passport", str(ckpt),
                 ontology=mine).target_status == "unseen target"


def test_training_time_loads_stay_strict(paper, ckpt, tmp_path):
    """Pre-trained init and resume never match by name: another class list (even only reordered) is refused."""
    for other in (_reordered(), _reordered(new_furniture=(), new_targets=())):
        actor = build_actor(MODEL, None, other)
        with pytest.raises(CheckpointMismatchError, match="class list"):
            load_weights(actor, ckpt, model_cfg=MODEL, ontology=other)
        with pytest.raises(CheckpointMismatchError, match="word-vector table"):
            load_weights(actor, ckpt, model_cfg=MODEL)
        with pytest.raises(CheckpointMismatchError, match="class list"):
            load_policy(ckpt, ontology=other)
    # resume: a snapshot of another ontology's run is another config (train starts over) and does not load
    assert config_diff({"env": {"ontology": "paper"}}, {"env": {"ontology": str(MINE)}}) == ["env.ontology"]
    env, actor = SemanticMapEnv(batch_size=2, seed=0, world=TINY_WORLD), build_actor(MODEL, None, paper)
    kw = dict(optim=torch.optim.Adam(actor.parameters()), loss_fn=torch.nn.Module(), schedule=None, env=env)
    save_snapshot(tmp_path, actor=actor, update=1, done_eps=2, curve=[], window={}, **kw)
    theirs = build_actor(MODEL, None, _reordered())
    kw["optim"] = torch.optim.Adam(theirs.parameters())
    with pytest.raises(KeysRLError, match="cannot be restored"):
        load_snapshot(tmp_path, actor=theirs, **kw)


def test_an_actor_without_class_names_reads_the_first_classes(paper):
    """An actor built in memory (no checkpoint) is taken to hold the first C classes; the same list: itself."""
    actor = build_actor(MODEL, None, paper)
    assert match_policy_classes(actor, paper.classes) is actor
    grown = match_policy_classes(actor, [*paper.classes, "lamp"])
    assert grown is not actor and grown.new_classes == ("lamp",) and policy_net(actor).num_classes == len(paper.classes)
