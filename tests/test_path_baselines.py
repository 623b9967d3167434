"""The path-aware oracle (keys_rl/baselines/paths.py) and the +experiment=travel preset."""

import pytest
import torch
from tensordict import TensorDict

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.baselines import BASELINES, make_baseline
from keys_rl.errors import ConfigError
from keys_rl.evaluate.episodes import run_episodes, summarize
from keys_rl.baselines.paths import TravelOraclePolicy, current_distances
from test_train import tiny_cfg, train_module


def _chain(prob, current):
    """Five poses in a chain 0-1-2-3-4 with posteriors ``prob`` and the robot at ``current``."""
    n = len(prob)
    return TensorDict({K.ACTION_MASK: torch.ones(1, n, dtype=torch.bool), K.ORACLE_PROB: torch.tensor([prob]),
                       K.CURRENT_POSE: torch.tensor([current]), K.POSE_MASK: torch.ones(1, n, dtype=torch.bool),
                       K.EDGE_INDEX: torch.tensor([[list(range(n - 1)), list(range(1, n))]]),
                       K.EDGE_MASK: torch.ones(1, n - 1, dtype=torch.bool)}, [1])


@pytest.mark.parametrize("current, nearer", [(1, 0), (3, 4)])
def test_prefers_the_nearer_of_two_equally_likely_poses(current, nearer):
    td = _chain([0.4, 0.0, 0.0, 0.0, 0.4], current)
    for seed in range(5):  # no tie: the same choice whatever the tie-breaking generator
        assert TravelOraclePolicy(seed=seed)(td.clone())[K.ACTION].item() == nearer
    assert make_baseline("oracle", seed=0)(td.clone())[K.ACTION].item() in (0, 4)


def test_probability_outweighs_a_short_walk_and_the_scale_sets_how_much():
    td = _chain([0.5, 0.0, 0.0, 0.0, 0.9], 1)  # 0.5 one hop away, 0.9 three hops away
    assert TravelOraclePolicy(scale=2.0)(td.clone())[K.ACTION].item() == 4  # 0.9 / 5 > 0.5 / 3
    assert TravelOraclePolicy(scale=0.1)(td.clone())[K.ACTION].item() == 0  # 0.5 / 1.1 > 0.9 / 3.1
    with pytest.raises(ConfigError, match="scale"):
        TravelOraclePolicy(scale=0)


def test_distances_before_the_first_goal_are_zero_and_need_path_tracking():
    td = SemanticMapEnv(batch_size=2, track_path=True).reset()  # no start pose: the robot is nowhere yet
    assert (current_distances(td)[td[K.POSE_MASK]] == 0).all()
    with pytest.raises(ConfigError, match="track_path"):
        current_distances(SemanticMapEnv(batch_size=2).reset())


def test_registered_and_walks_shorter_than_the_exact_oracle(tiny_world):
    assert "oracle_travel" in BASELINES
    spl = {}
    for name in ("oracle", "oracle_travel"):
        env = SemanticMapEnv(batch_size=64, seed=0, world=tiny_world, privileged=True, track_path=True,
                             start_pose="random")
        spl[name] = summarize(run_episodes(env, make_baseline(name, seed=0), 128, progress=False), env.ontology,
                              name, "train")["spl"]
    assert spl["oracle_travel"] > spl["oracle"]


def test_travel_preset_composes_and_trains_on_a_tiny_world(tmp_path):
    cfg = tiny_cfg(tmp_path, "+experiment=travel", "train.episodes=128", "eval.episodes=64", "eval.batch_size=64")
    assert cfg.env.start_pose == "random" and cfg.env.travel_cost > 0 and cfg.env.history_distance
    assert cfg.env.history_window > 0  # the local distance column (the fast history shortcut applies)
    m = train_module().train(cfg)
    assert "spl" in m["train"] and "spl" in m["baselines"]["oracle_travel"]["train"]
