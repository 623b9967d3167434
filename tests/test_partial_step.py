"""keys_rl.envs.partial_step: a step of the rows still playing is the full step on those rows."""

from pathlib import Path

import pytest
import torch
from tensordict.nn import TensorDictModule

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.envs.partial_step import MAX_SHARE, MIN_ROWS, steps_partially
from keys_rl.evaluate import run_episodes
from keys_rl.masks import uniform_choice
from keys_rl.world import load_map

APARTMENT = Path(__file__).resolve().parent.parent / "examples" / "apartment.json"


def test_partial_steps_only_in_large_batches_with_few_rows_playing():
    assert steps_partially(MIN_ROWS, int(MAX_SHARE * MIN_ROWS))
    assert not steps_partially(MIN_ROWS, int(MAX_SHARE * MIN_ROWS) + 1)
    assert not steps_partially(MIN_ROWS - 1, 1)
    assert SemanticMapEnv(batch_size=MIN_ROWS, world={"num_poses": 40, "landmarks_min": 5,
                                                     "landmarks_max": 15}).steps_partially(1)


@pytest.mark.parametrize("privileged", [False, True])
def test_a_partial_step_on_a_map_with_loops_is_the_full_step_of_the_playing_rows(privileged):
    """The apartment's doors make loops (all-pairs distance tables, looked up by each row's map): in a partial step
    the rows that play get the full step's observation, reward and state, and the others stay as they were."""
    lay = load_map(APARTMENT, "paper").to_layout()
    B = 300
    envs = [SemanticMapEnv(batch_size=B, layouts=lay, seed=5, start_pose="random", track_path=True,
                           privileged=privileged) for _ in range(2)]
    assert not envs[0]._lengths.chain.any() and envs[0].steps_partially(100)
    tds = [e.reset() for e in envs]
    played = torch.zeros(B, dtype=torch.bool)
    played[torch.randperm(B, generator=torch.Generator().manual_seed(1))[:100]] = True
    same = lambda a, b: torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)  # noqa: E731
    for t in range(2):  # the second step moves from the first goal
        action = uniform_choice(tds[0][K.ACTION_MASK], torch.Generator().manual_seed(t))
        before = envs[1]._state.clone()
        full = envs[0].step(tds[0].set(K.ACTION, action))["next"]
        part = envs[1].step(tds[1].set(K.ACTION, torch.where(played, action, 0)).set("_step", played))["next"]
        assert set(part.keys(True, True)) == set(full.keys(True, True))
        for key in full.keys(True, True):
            same(part.get(key)[played], full.get(key)[played])
        assert bool(part[K.DISTANCE][played].gt(0).any()) and bool(part[K.REWARD][~played].eq(0).all())
        after = envs[1]._state
        assert set(after.keys()) == set(before.keys())
        for key in before.keys():
            same(after.get(key)[~played], before.get(key)[~played])
            same(after.get(key)[played], envs[0]._state.get(key)[played])
        tds = [full, part]


def test_evaluation_waves_on_a_map_with_loops_take_partial_steps_and_play_the_same_episodes(monkeypatch):
    """run_episodes with a wave of 300 rows on the apartment (eval.episodes=1000 used to fail there): once most
    episodes are over only the rows still playing act and step, and a deterministic policy plays the very same
    episodes as with full steps."""
    calls, real = [], SemanticMapEnv._partial_step
    monkeypatch.setattr(SemanticMapEnv, "_partial_step", lambda self, *a: calls.append(1) or real(self, *a))
    greedy = TensorDictModule(lambda m, p: torch.where(m, p, -1.0).argmax(-1),  # the first best pose: no ties drawn
                              in_keys=[K.ACTION_MASK, K.ORACLE_PROB], out_keys=[K.ACTION])
    lay = load_map(APARTMENT, "paper").to_layout()
    res = []
    for sub in (True, False):
        env = SemanticMapEnv(batch_size=300, layouts=lay, seed=3, start_pose="random", track_path=True,
                             privileged=[K.ORACLE_PROB])
        res.append(run_episodes(env, greedy, 300, progress=False, sub_batch=sub))
    assert calls  # the partial steps ran
    assert res[0]["steps"].min() < res[0]["steps"].max()
    for key in res[1]:
        assert torch.equal(res[0][key], res[1][key]), key
