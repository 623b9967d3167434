"""Tests of keys_rl.envs.cache (and keys_rl.store.atomic): cached layouts are exactly the generated ones, keyed by
everything they depend on, written whole or not at all, safe with concurrent writers, and used by make_env."""

import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from keys_rl.store.atomic import atomic_write
from keys_rl.envs import cache, make_env
from keys_rl.envs.cache import cached_environment, clear_memo, environment_key, layout_cache_dir
from keys_rl.world import Ontology, WorldConfig, as_ontology, environment

IDS = [3, 4, 5]
ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def world(tiny_world):
    return WorldConfig.from_config(tiny_world)


@pytest.fixture
def onto():
    return as_ontology("paper")


@pytest.fixture(autouse=True)
def _empty_memo():
    clear_memo()
    yield
    clear_memo()


@pytest.fixture
def generated(monkeypatch):
    """How often the cache fell through to generating (a list, one entry of ids per generation)."""
    calls = []

    def counting(ids, world, onto):
        calls.append(list(ids))
        return environment(ids, world, onto)

    monkeypatch.setattr(cache, "environment", counting)
    return calls


def assert_same(a, b):
    (la, ma), (lb, mb) = a, b
    assert sorted(la.keys()) == sorted(lb.keys()) and la.batch_size == lb.batch_size
    for k in la.keys():
        assert la[k].dtype == lb[k].dtype and torch.equal(la[k], lb[k]), k
    assert ma.dtype == mb.dtype and torch.equal(ma, mb)


def key_file(folder, world, onto, ids=IDS) -> Path:
    return Path(folder) / f"{environment_key(ids, world, onto)}.pt"


def test_file_cache_gives_exactly_the_generated_tensors(tmp_path, world, onto, generated):
    ref = environment(IDS, world, onto)
    assert_same(cached_environment(IDS, world, onto, cache_dir=tmp_path), ref)
    assert generated == [IDS] and key_file(tmp_path, world, onto).is_file()
    clear_memo()
    assert_same(cached_environment(IDS, world, onto, cache_dir=tmp_path), ref)  # read from the file
    assert generated == [IDS]
    assert [p.name for p in tmp_path.iterdir()] == [key_file(tmp_path, world, onto).name]  # no temporary files


def test_memo_generates_once_and_hands_out_copies(world, onto, generated):
    first = cached_environment(IDS, world, onto)
    first[0]["node_class"].fill_(7)
    first[1].fill_(0.5)
    again = cached_environment(tuple(IDS), world, onto)
    assert generated == [IDS]
    assert_same(again, environment(IDS, world, onto))
    cached_environment([3], world, onto)
    assert generated == [IDS, [3]]


def test_memo_keeps_the_most_recent_results(world, onto, generated, monkeypatch):
    monkeypatch.setattr(cache, "MEMO_SIZE", 2)
    for ids in ([1], [2], [1], [3], [1], [2]):
        cached_environment(ids, world, onto)
    assert generated == [[1], [2], [3], [2]]  # [1] stayed (used last), [2] was dropped for [3]


def test_key_covers_what_the_maps_depend_on(world, onto, tmp_path, monkeypatch):
    key = environment_key(IDS, world, onto)
    assert environment_key(list(reversed(IDS)), world, onto) != key
    assert environment_key(IDS, WorldConfig.from_config({**world.to_dict(), "visibility_prob": 0.4}), onto) != key
    data = {"rooms": {r: list(f) for r, f in zip(onto.rooms, onto.room_furniture)},
            "targets": {t: list(a) for t, a in onto.targets.items()},
            "unseen_targets": {t: list(a) for t, a in onto.unseen_targets.items()}}
    assert environment_key(IDS, world, Ontology.from_dict(data, source="elsewhere.yaml")) == key  # content, not path
    first = next(iter(data["targets"]))
    data["targets"][first] = data["targets"][first][:1]
    assert environment_key(IDS, world, Ontology.from_dict(data)) != key
    monkeypatch.setattr(cache, "_generator_version", lambda: "another generator")
    assert environment_key(IDS, world, onto) != key


def test_damaged_or_foreign_files_are_generated_again(tmp_path, world, onto, generated):
    path = key_file(tmp_path, world, onto)
    path.write_bytes(b"not a torch file")
    ref = environment(IDS, world, onto)
    assert_same(cached_environment(IDS, world, onto, cache_dir=tmp_path), ref)
    assert len(generated) == 1
    clear_memo()
    assert_same(cached_environment(IDS, world, onto, cache_dir=tmp_path), ref)  # the file was replaced
    assert len(generated) == 1
    other = key_file(tmp_path, world, onto, [6])
    os.replace(path, other)  # a whole file, but of another key
    clear_memo()
    assert_same(cached_environment([6], world, onto, cache_dir=tmp_path), environment([6], world, onto))
    assert len(generated) == 2


def test_a_failed_write_leaves_no_file(tmp_path, world, onto, monkeypatch):
    def half_then_fail(obj, f):
        Path(f).write_bytes(b"half a file")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", half_then_fail)
    with pytest.warns(UserWarning, match="env.cache_dir"):
        got = cached_environment(IDS, world, onto, cache_dir=tmp_path)
    assert_same(got, environment(IDS, world, onto))
    assert list(tmp_path.iterdir()) == []


def test_unwritable_directory_only_loses_the_cache(tmp_path, world, onto):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.warns(UserWarning, match="cannot be written"):
        got = cached_environment(IDS, world, onto, cache_dir=blocker / "layouts")
    assert_same(got, environment(IDS, world, onto))


def test_concurrent_writers_never_show_half_a_file(tmp_path):
    """Writers replace one file over and over while a reader loads it: every write succeeds, every read is one
    whole version."""
    path = tmp_path / "shared.pt"
    versions = [torch.full((1 << 18,), float(v)) for v in range(4)]
    atomic_write(path, lambda tmp: torch.save(versions[0], tmp))
    stop, seen, errors = threading.Event(), set(), []

    def writer(v):
        try:
            for _ in range(15):
                atomic_write(path, lambda tmp: torch.save(versions[v], tmp))
        except Exception as e:  # noqa: BLE001 (e.g. another writer renamed a shared temporary file away)
            errors.append(e)

    def reader():
        while not stop.is_set():
            try:
                t = torch.load(path, weights_only=True)
            except Exception as e:  # noqa: BLE001
                errors.append(e)
                continue
            if not any(torch.equal(t, v) for v in versions):
                errors.append("mixed")
            seen.add(float(t[0]))

    threads = [threading.Thread(target=writer, args=(v,)) for v in range(4)]
    r = threading.Thread(target=reader)
    r.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    r.join()
    assert errors == [] and seen
    assert [p.name for p in tmp_path.iterdir()] == ["shared.pt"]


@pytest.mark.slow
def test_jobs_filling_one_cache_at_once(tmp_path, tiny_world):
    """Processes that build the same held-out maps at the same moment all get them, and the file is whole."""
    code = ("import sys, torch; from keys_rl.envs.cache import cached_environment; from keys_rl.world import "
            "WorldConfig, as_ontology; w = WorldConfig.from_config(%r); "
            "l, m = cached_environment(list(range(1000, 1040)), w, as_ontology('paper'), cache_dir=sys.argv[1]); "
            "torch.save((l.to_dict(), m), sys.argv[2])") % tiny_world
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "cache"), str(tmp_path / f"out{k}.pt")],
                              env=env) for k in range(3)]
    assert [p.wait(timeout=300) for p in procs] == [0, 0, 0]
    world = WorldConfig.from_config(tiny_world)
    ids = list(range(1000, 1040))
    ref = environment(ids, world, as_ontology("paper"))
    for k in range(3):
        layouts, models = torch.load(tmp_path / f"out{k}.pt", weights_only=True)
        assert all(torch.equal(layouts[key], ref[0][key]) for key in ref[0].keys()) and torch.equal(models, ref[1])
    assert [p.name for p in (tmp_path / "cache").iterdir()] == [key_file(tmp_path, world, as_ontology("paper"), ids).name]
    assert_same(cache._load(key_file(tmp_path / "cache", world, as_ontology("paper"), ids), environment_key(
        ids, world, as_ontology("paper")), len(ids)), ref)


@pytest.mark.parametrize("cache_dir", ["files", None])
def test_make_env_uses_env_cache_dir(tmp_path, tiny_world, cache_dir, generated):
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    assert cfg.cache_dir  # on by default
    cfg.world, cfg.unseen_ids.count = tiny_world, 4
    cfg.cache_dir = None if cache_dir is None else str(tmp_path / cache_dir)
    env = make_env(cfg, "unseen_env", batch_size=8)
    assert [p.suffix for p in tmp_path.rglob("*")] == ([] if cache_dir is None else ["", ".pt"])
    make_env(cfg, "unseen_classes", batch_size=8)  # the same ids: the memo
    assert generated == [env.env_ids]
    with layout_cache_dir(tmp_path / "elsewhere"):  # make_env's own setting wins inside a block
        make_env(cfg, "train", batch_size=8)
    assert not (tmp_path / "elsewhere").exists()
