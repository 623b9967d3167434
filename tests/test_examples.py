"""The scripts of examples/ run as a TorchRL user runs them, on a tiny world (their ``main(argv)``)."""

import importlib.util
import math
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_custom_ppo_loop_runs_and_evaluates_on_shared_episodes():
    out = load("custom_loop_ppo").main(["--tiny", "--iterations", "2", "--rows", "8"])
    assert out["learned"]["episodes"] == out["random"]["episodes"] == 200


@pytest.mark.slow
def test_custom_ppo_loop_learns():
    out = load("custom_loop_ppo").main(["--tiny"])
    assert out["learned"]["success_rate"] > out["random"]["success_rate"] + 0.3, out


@pytest.mark.slow
def test_parallel_env_workers_play_distinct_episodes():
    out = load("parallel_env").main(["--tiny", "--rows", "4", "--batches", "2"])
    assert out["batch_shape"] == (2, 4, 10)
    first = out["first_targets"]
    assert len(first) == 2 and first[0] != first[1]  # the workers' env seeds differ
    assert out["episodes"] >= 2 * 4 * 2  # every row ends at least one episode per batch (budget 10 = steps per batch)


def test_dqn_loop_runs_on_the_env_spec():
    out = load("custom_loop_dqn").main(["--tiny", "--iterations", "8", "--rows", "32", "--eval-episodes", "40"])
    assert out["frames"] == 8 * 32 * 5 and out["learned"]["train"]["episodes"] == 40


def test_discrete_sac_loop_gives_finite_losses():
    out = load("custom_loop_sac").main(["--tiny", "--iterations", "8", "--eval-episodes", "40"])
    assert out["losses"] and all(math.isfinite(v) for v in out["losses"].values()), out["losses"]
    assert out["losses"]["alpha"] < 0.05  # the entropy is above the reachable target: the temperature falls


def test_offline_replay_dumps_loads_and_trains():
    out = load("offline_replay").main(["--tiny", "--frames", "1600", "--updates", "20", "--eval-episodes", "40"])
    assert out["frames"] == 1600 and out["learned"]["episodes"] == 40


@pytest.mark.slow
@pytest.mark.parametrize("name, argv", [("custom_loop_dqn", []), ("custom_loop_sac", []),
                                         ("offline_replay", [])])
def test_value_based_loops_learn(name, argv):
    out = load(name).main(["--tiny", *argv])
    learned, random = out["learned"], out["random"]
    learned, random = learned.get("train", learned), random.get("train", random)
    assert learned["success_rate"] > random["success_rate"] + 0.3, (learned["success_rate"], random["success_rate"])


@pytest.mark.slow
def test_custom_ppo_loop_on_a_parallel_env_of_distinct_workers():
    import warnings

    from keys_rl.envs import IdenticalWorkersWarning
    with warnings.catch_warnings():
        warnings.simplefilter("error", IdenticalWorkersWarning)  # set_seed gave the workers seeds of their own
        out = load("custom_loop_ppo").main(["--tiny", "--workers", "2", "--iterations", "2", "--rows", "4"])
    assert out["learned"]["episodes"] == 200
