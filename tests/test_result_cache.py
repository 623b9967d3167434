"""The baselines' results stored once per cache folder and read by later jobs: the same metrics, no recomputation."""

import importlib
import json

from test_train import compose_cfg, tiny_cfg, train_module

from keys_rl.store.result_cache import cached_result, result_key

evaluate_module = importlib.import_module("keys_rl.evaluate.run")


def _counting():
    calls = []

    def compute():
        calls.append(1)
        return {"success_rate": 0.25, "per_class": (1, 2)}
    return calls, compute


def test_a_stored_result_is_read_back_and_a_damaged_or_foreign_file_computed_again(tmp_path):
    calls, compute = _counting()
    spec = {"baseline": "oracle", "episodes": 10}
    first = cached_result(tmp_path, spec, compute)
    assert first == {"success_rate": 0.25, "per_class": [1, 2]}  # as JSON gives it back, also when computed
    assert cached_result(tmp_path, dict(reversed(spec.items())), compute) == first and len(calls) == 1
    cached_result(tmp_path, {**spec, "episodes": 11}, compute)  # another spec: another entry
    assert len(calls) == 2 and len(list(tmp_path.glob("*.json"))) == 2
    path = tmp_path / f"{result_key(spec)}.json"
    path.write_text(path.read_text()[:20])  # torn
    assert cached_result(tmp_path, spec, compute) == first and len(calls) == 3
    path.write_text(json.dumps({"key": "another", "result": {"success_rate": 1.0}}))
    assert cached_result(tmp_path, spec, compute) == first and len(calls) == 4
    assert json.loads(path.read_text())["key"] == result_key(spec)  # replaced
    assert not list(tmp_path.glob(".*.tmp"))


def test_sweep_jobs_share_the_baselines_and_get_the_metrics_of_an_uncached_run(tmp_path, monkeypatch):
    train = train_module()
    extra = ["train.episodes=64", "eval.baselines=[random,oracle]", "log.plot=false"]
    plain_run = train.train(tiny_cfg(tmp_path / "plain", *extra))
    cache = tmp_path / "cache"
    first = train.train(tiny_cfg(tmp_path / "a", *extra, "seed=1", f"eval.baseline_cache={cache}"))
    assert len(list(cache.glob("*.json"))) == 2  # random and oracle on the train set
    played = []
    real = evaluate_module.evaluate  # the function keys_rl.evaluate.evaluate_run calls for every policy it plays
    monkeypatch.setattr(evaluate_module, "evaluate", lambda policy, *a, **k: played.append(policy) or real(policy, *a, **k))
    second = train.train(tiny_cfg(tmp_path / "b", *extra, "seed=2", f"eval.baseline_cache={cache}",
                                  f"env.cache_dir={tmp_path / 'layouts_b'}"))  # its layouts cached elsewhere
    assert len(played) == 1 and not isinstance(played[0], str)  # the learned policy only: no baseline played again
    for m in (first, second):
        assert json.dumps(m["baselines"], sort_keys=True) == json.dumps(plain_run["baselines"], sort_keys=True)


def test_the_env_cache_folder_is_no_part_of_a_baselines_key(tmp_path):
    """Two jobs differing only in env.cache_dir (a folder) share one entry; a setting that changes the episodes
    (env.world.num_poses) is another entry."""
    calls, compute = _counting()
    spec = evaluate_module.baseline_spec
    mine, theirs = compose_cfg("env.cache_dir=/tmp/mine"), compose_cfg("env.cache_dir=/srv/theirs")
    cached_result(tmp_path, spec(mine, "oracle", "train"), compute)
    cached_result(tmp_path, spec(theirs, "oracle", "train"), compute)
    assert len(calls) == 1
    cached_result(tmp_path, spec(compose_cfg("env.cache_dir=/tmp/mine", "env.world.num_poses=500"), "oracle", "train"),
                  compute)
    cached_result(tmp_path, spec(mine, "oracle", "unseen_env"), compute)
    assert len(calls) == 3 and len(list(tmp_path.glob("*.json"))) == 3
