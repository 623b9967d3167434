"""``keys_rl.query``: rankings equal the env's policy outputs, any word with a vector, clear errors, plots."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from torchrl.modules import MaskedCategorical

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.store.checkpoint import load_policy, save_checkpoint
from keys_rl.errors import KeysRLError
from keys_rl.world import load_map, load_vectors, Ontology, class_vectors, match_class_vectors
from keys_rl.nn import GCNPolicyNet, build_actor, policy_net
from keys_rl.query import format_ranking, main as query_main, query, rank
from keys_rl.query.plot import plot_file, plot_query

ROOT = Path(__file__).resolve().parent.parent
APARTMENT = ROOT / "examples" / "apartment.json"
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}


@pytest.fixture(scope="module")
def onto():
    return Ontology.load("paper")


@pytest.fixture(scope="module")
def apartment(onto):
    return load_map(APARTMENT, onto)


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory, onto):
    """An untrained policy, saved as a training run would save it."""
    torch.manual_seed(3)
    path = tmp_path_factory.mktemp("ckpt") / "policy.pt"
    save_checkpoint(path, build_actor(MODEL, {"source": "bundled"}, onto), model_cfg=MODEL,
                    vocab_cfg={"source": "bundled"}, ontology=onto)
    return path


def env_probabilities(actor, layout, target_id, **env_kw):
    """The actor's first-goal distribution in a SemanticMapEnv playing ``layout``, for ``target_id``."""
    env = SemanticMapEnv(batch_size=1, layouts=layout, seed=0, **env_kw)
    td = env.reset()
    td.set(K.TARGET, torch.tensor([target_id]))
    td = actor(td)
    return MaskedCategorical(logits=td[K.LOGITS], mask=td[K.ACTION_MASK]).probs[0], td[K.ACTION_MASK][0]


@pytest.mark.parametrize("target", ["keys", "milk", "t-shirt"])
def test_ranking_equals_the_env_policy(apartment, ckpt, onto, target):
    res = query(apartment, target, ckpt)
    probs, mask = env_probabilities(load_policy(ckpt, ontology=onto), apartment.to_layout(), onto.class_id(target))
    P = apartment.num_poses
    assert mask[:P].all() and not mask[P:].any()
    assert torch.allclose(res.probabilities, probs[:P], atol=1e-7, rtol=1e-5)
    assert res.probabilities.sum().item() == pytest.approx(1.0, abs=1e-5)
    ranking = rank(apartment, target, ckpt)
    assert [r["index"] for r in ranking] == torch.sort(-probs[:P].double(), stable=True).indices.tolist()
    assert [r["pose"] for r in ranking] == [apartment.pose_ids[r["index"]] for r in ranking]
    assert all(r["logit"] == pytest.approx(float(res.logits[r["index"]])) for r in ranking)


def test_unseen_ontology_target(apartment, ckpt, onto):
    """wallet is in the ontology (an unseen target) but never trained on: no table extension needed."""
    res = query(apartment, "wallet", ckpt)
    assert res.target_status == "unseen target" and res.map.classes == apartment.classes
    probs, _ = env_probabilities(load_policy(ckpt, ontology=onto), apartment.to_layout(), onto.class_id("wallet"),
                                 targets="unseen")
    assert torch.allclose(res.probabilities, probs[: apartment.num_poses], atol=1e-7, rtol=1e-5)


def test_word_outside_the_ontology(apartment, ckpt, onto):
    """A new word: the map's class table and the net's frozen table both grow by its vector."""
    actor = load_policy(ckpt, ontology=onto)
    before = policy_net(actor).class_vectors.clone()
    res = query(apartment, "passport", actor)
    assert res.target_status == "new word" and res.map.classes[-1] == "passport"
    assert res.target_id == len(onto.classes)
    assert torch.equal(policy_net(actor).class_vectors, before)  # the caller's actor is untouched
    # reference: a network built on the full table of the extended class list, same weights
    net = policy_net(actor)
    ref = GCNPolicyNet(class_vectors(list(res.map.classes), {"source": "bundled"}), MODEL["gcn_channels"],
                       MODEL["mlp_channels"])
    loaded = ref.load_state_dict({k: v for k, v in net.state_dict().items() if k != "class_vectors"}, strict=False)
    assert loaded.missing_keys == ["class_vectors"] and not loaded.unexpected_keys
    lay = res.map.to_layout()
    target = torch.tensor([res.target_id])
    logits = ref(lay[K.NODE_CLASS], lay[K.EDGE_INDEX], lay[K.EDGE_MASK], target, lay[K.POSE_MASK])
    assert torch.allclose(res.logits, logits[0, : apartment.num_poses], atol=1e-6)
    assert not torch.allclose(res.probabilities, query(apartment, "keys", actor).probabilities)
    assert torch.equal(query(apartment, "passport", ckpt).probabilities, res.probabilities)  # path == actor


def test_word_without_a_vector_is_a_clear_error(apartment, ckpt):
    with pytest.raises(KeysRLError) as err:
        query(apartment, "flibbertigibbet", ckpt)
    msg = str(err.value)
    assert "'flibbertigibbet'" in msg and "no word vector" in msg and "Closest known words: " in msg
    assert "bundled GloVe" in msg


def test_vocabulary_that_does_not_reproduce_the_checkpoint(apartment, tmp_path, onto):
    path = tmp_path / "policy.pt"  # vectors trained with preprocess=unit, metadata claims raw
    save_checkpoint(path, build_actor(MODEL, {"preprocess": "unit"}, onto), model_cfg=MODEL,
                    vocab_cfg={"preprocess": "raw"}, ontology=onto)
    query(apartment, "keys", path)  # an ontology word needs no new vector: fine
    with pytest.raises(KeysRLError, match="different vectors"):
        query(apartment, "passport", path)


def test_matched_class_vectors_keep_the_stored_rows():
    known = ["<pose>", "sofa", "keys"]
    stored = class_vectors(known)
    out, new = match_class_vectors(stored, known, [*known, "wallet", "dining table"], None)
    assert torch.equal(out[:3], stored) and torch.allclose(out[3:], class_vectors(["wallet", "dining table"]))
    assert new == ("wallet", "dining table")
    assert match_class_vectors(stored, known, known, None)[0] is stored


def test_oracles_equal_the_env_scores(apartment, onto):
    """oracle / oracle_paper rankings are the env's privileged scores at the start of an episode."""
    env = SemanticMapEnv(batch_size=64, layouts=apartment.to_layout(), env_id=4, privileged=True, seed=0)
    td = env.reset()
    P = apartment.num_poses
    checked = 0
    for target in {onto.classes[int(t)] for t in td[K.TARGET]}:
        row = int((td[K.TARGET] == onto.class_id(target)).nonzero()[0, 0])
        for kind, key in (("oracle", K.ORACLE_PROB), ("oracle_paper", K.ORACLE_PAPER)):
            res = query(apartment, target, kind, env_id=4)
            assert torch.allclose(res.probabilities, td[key][row, :P], atol=1e-6), (target, kind)
            checked += 1
    assert checked >= 6
    keys = rank(apartment, "keys", "oracle", top=3, env_id=4)
    assert [r["rank"] for r in keys] == [1, 2, 3] and keys[0]["probability"] >= keys[-1]["probability"]


def test_oracle_needs_an_ontology_target(apartment):
    for word in ("passport", "sofa"):
        with pytest.raises(KeysRLError, match="only for its target classes"):
            query(apartment, word, "oracle")
    uniform = query(apartment, "passport", "random").probabilities
    assert torch.allclose(uniform, torch.full((apartment.num_poses,), 1 / apartment.num_poses))


def test_ranking_rows(apartment):
    rows = rank(apartment, "milk", "oracle", top=4)
    assert len(rows) == 4 and rows[0]["room"] == "kitchen"
    assert any(lm["class"] == "fridge" for lm in rows[0]["landmarks"])
    assert rows[0]["pose"] == apartment.pose_ids[rows[0]["index"]]
    assert len(rank(APARTMENT, "milk", "oracle")) == apartment.num_poses
    with pytest.raises(KeysRLError, match="top"):
        rank(apartment, "milk", "oracle", top=0)
    with pytest.raises(KeysRLError, match="does not exist"):
        rank(apartment, "milk", "missing/policy.pt")
    with pytest.raises(KeysRLError, match="Did you mean 'oracle'"):
        rank(apartment, "milk", "orakle")


def test_maps_with_extra_landmark_classes(onto, ckpt):
    """A lamp is no ontology class: a learned policy reads its vector; the oracle gives it P = 0."""
    data = json.loads(APARTMENT.read_text())
    data["landmarks"].append({"id": "lamp", "class": "lamp"})
    data["visibility"].append({"landmark": "lamp", "pose": "p30"})
    m = load_map(data, onto)
    assert m.extra_classes == ("lamp",)
    res = query(m, "passport", ckpt)
    assert res.map.classes[-2:] == ("lamp", "passport")
    assert res.probabilities.sum().item() == pytest.approx(1.0, abs=1e-5)
    base = query(load_map(APARTMENT, onto), "keys", "oracle").probabilities
    assert torch.allclose(query(m, "keys", "oracle").probabilities, base)


def test_plots(apartment, tmp_path, onto):
    out = plot_query(query(apartment, "keys", "oracle"), tmp_path / "a" / "keys.png", top=5)
    assert out.is_file() and out.stat().st_size > 20_000
    chain = load_map({"format": "keys_rl.map", "version": 1, "poses": [{"id": i} for i in range(30)],
                      "landmarks": [{"id": "s", "class": "sofa"}, {"id": "t", "class": "TV"}],
                      "edges": [{"source": i, "target": i + 1} for i in range(29)],
                      "visibility": [{"landmark": "s", "pose": 3}, {"landmark": "t", "pose": 20}]}, onto)
    loop = load_map({**chain.to_dict(), "edges": chain.to_dict()["edges"] + [{"source": 0, "target": 29}]}, onto)
    for m, name in ((chain, "chain.png"), (loop, "loop.png")):
        assert plot_query(query(m, "remote", "oracle"), tmp_path / name).stat().st_size > 10_000


def _cli(*args):
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    return subprocess.run([sys.executable, "-m", "keys_rl.query", "--map", str(APARTMENT), *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)


def test_cli_table_json_and_plot(tmp_path, ckpt):
    png = tmp_path / "q.png"
    proc = _cli("--target", "keys", "--policy", "oracle", "--top", "3", "--plot", str(png))
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert lines[0].startswith("Where to look for: keys (training target)") and lines[2].startswith("rank")
    assert len([ln for ln in lines if ln.strip()[:1].isdigit()]) == 3 and png.stat().st_size > 20_000
    proc = _cli("--target", "wallet", "--checkpoint", str(ckpt), "--json", "--top", "0")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["target_status"] == "unseen target" and len(out["poses"]) == 32


def test_cli_errors_are_one_paragraph(ckpt):
    proc = _cli("--target", "flibbertigibbet", "--checkpoint", str(ckpt))
    err = proc.stderr.strip()
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and err.startswith("error:") and "\n\n" not in err
    assert "flibbertigibbet" in err and "Closest known words" in err
    proc = _cli("--target", "passport", "--policy", "oracle")
    assert proc.returncode == 2 and "passport" in proc.stderr and "Traceback" not in proc.stderr


def test_cli_plot_path_is_checked_before_the_query_and_reported_as_written(tmp_path, capsys):
    """``--plot NAME`` writes and prints ``NAME.png``; a bad plot path is a user error before any ranking."""
    args = ["--map", str(APARTMENT), "--target", "keys", "--policy", "oracle", "--top", "2", "--plot"]
    assert query_main([*args, str(tmp_path / "keys")]) == 0
    assert (tmp_path / "keys.png").stat().st_size > 20_000 and not (tmp_path / "keys").exists()
    assert capsys.readouterr().out.splitlines()[-1] == f"plot: {tmp_path / 'keys.png'}"
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    for bad, words in ((tmp_path / "x.xyz", ("'.xyz'", ".png", ".svg")), (blocker / "q.png", ("is a file",)),
                       (tmp_path, ("is a folder",))):
        with pytest.raises(SystemExit) as exit_:
            query_main([*args, str(bad)])
        out, err = capsys.readouterr()
        assert exit_.value.code == 2 and err.startswith("error:") and "Fix:" in err and str(bad) in err, err
        assert all(w in err for w in words)
        assert out == ""  # checked before the ranking is computed and printed


def test_plot_file_names_the_file_it_writes(tmp_path, monkeypatch):
    assert plot_file(tmp_path / "a" / "keys") == tmp_path / "a" / "keys.png"
    assert plot_file(tmp_path / "keys.PDF") == tmp_path / "keys.PDF"
    with pytest.raises(KeysRLError, match="is a folder"):
        plot_file(tmp_path)
    if Path("/proc/self").is_dir():  # Linux: nobody, not even root, creates files in /proc
        with pytest.raises(KeysRLError, match="cannot be written"):
            plot_file("/proc/keys_rl_test/keys.png")
    read_only = tmp_path / "read_only.png"
    read_only.write_bytes(b"")
    monkeypatch.setattr(os, "access", lambda path, mode: Path(path) != read_only)
    with pytest.raises(KeysRLError, match="read-only"):
        plot_file(read_only)


def test_a_checkpoint_whose_vector_file_moved_answers_from_its_stored_vectors(apartment, onto, tmp_path):
    """The vectors of the policy's classes travel in its weights: with the fastText file it was trained with gone,
    ontology words still work; a new word needs the file, and the error names the option query takes (--vectors)."""
    wv = load_vectors()  # the bundled rows, written as a fastText .vec file: same vectors, another source
    vec = tmp_path / "vectors.vec"
    vec.write_text(f"{len(wv.words)} {wv.dim}\n" + "".join(
        f"{w} {' '.join(f'{x:.6f}' for x in wv.vector(w).tolist())}\n" for w in wv.words if " " not in w))
    vocab = {"source": "fasttext", "path": str(vec), "cache_dir": str(tmp_path / "cache")}
    path = tmp_path / "policy.pt"
    save_checkpoint(path, build_actor(MODEL, vocab, onto), model_cfg=MODEL, vocab_cfg=vocab, ontology=onto)
    before = {w: query(apartment, w, path).probabilities for w in ("keys", "wallet", "passport")}
    moved = vec.rename(tmp_path / "moved.vec")
    for word in ("keys", "wallet"):  # a training target and an unseen ontology target
        assert torch.equal(query(APARTMENT, word, path).probabilities, before[word])
    with pytest.raises(KeysRLError, match=r"\['passport'\] are new to the policy.*--vectors FILE"):
        query(APARTMENT, "passport", path)
    assert torch.equal(query(APARTMENT, "passport", path, vocab={"path": str(moved)}).probabilities,
                       before["passport"])
    proc = _cli("--target", "passport", "--checkpoint", str(path), "--top", "1")
    assert proc.returncode == 2 and "--vectors FILE" in proc.stderr and "Traceback" not in proc.stderr
    proc = _cli("--target", "passport", "--checkpoint", str(path), "--top", "1", "--vectors", str(moved))
    assert proc.returncode == 0, proc.stderr


def test_the_oracle_prints_zero_not_minus_zero(apartment):
    """Poses that see nothing that can hold the target score 0.0, never -0.0 (printed as -0.0000)."""
    res = query(apartment, "keys", "oracle")
    zero = res.probabilities == 0
    assert zero.any() and not torch.signbit(res.probabilities[zero]).any()
    assert "-0.0000" not in format_ranking(res, res.ranking())
