"""Tests of keys_rl.objectives.returns: valid steps, reward-to-go (against TorchRL's), episode statistics."""

import pytest
import torch
from torchrl.objectives.value.functional import reward2go

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.nn import GCNPolicyNet, make_actor
from keys_rl.objectives import episode_stats, reward_to_go, valid_steps
from keys_rl.world import Ontology, class_vectors


def test_valid_steps_and_reward_to_go_by_hand():
    done = torch.tensor([[0, 0, 1, 1], [1, 1, 1, 1], [0, 0, 0, 1]], dtype=torch.bool)[..., None]
    valid = valid_steps(done)
    assert valid.tolist() == [[True, True, True, False], [True, False, False, False], [True, True, True, True]]
    reward = torch.tensor([[0, 0, 1, 1], [1, 1, 1, 1], [0, 0, 0, 0]], dtype=torch.float)  # padding repeats rewards
    g = reward_to_go(reward, valid, 0.5)
    torch.testing.assert_close(g, torch.tensor([[0.25, 0.5, 1.0, 0.0], [1.0, 0, 0, 0], [0, 0, 0, 0]]))


@pytest.mark.parametrize("gamma", [1.0, 0.9, 0.5, 0.1])  # reward2go fails on gamma=0 (an empty series)
def test_reward_to_go_equals_torchrl_reward2go_on_complete_episodes(gamma):
    """Rows of random lengths, each ending in ``done`` (then padding, done again); random rewards also on padding."""
    g = torch.Generator().manual_seed(0)
    B, T = 16, 9
    length = torch.randint(1, T + 1, (B,), generator=g)
    done = (torch.arange(T)[None] >= length[:, None] - 1)[..., None]  # [B, T, 1], as the rollout stores it
    reward = torch.rand(B, T, 1, generator=g)
    valid = valid_steps(done)
    assert valid.sum(1).tolist() == length.tolist()
    ours = reward_to_go(reward, valid, gamma)
    theirs = reward2go(reward, done, gamma).squeeze(-1)  # time_dim=-2 of [B, T, 1]
    torch.testing.assert_close(ours[valid], theirs[valid])
    assert (ours[~valid] == 0).all()


def test_reward_to_go_equals_torchrl_reward2go_on_a_rollout(tiny_world):
    torch.manual_seed(0)
    env = SemanticMapEnv(batch_size=16, seed=0, world=tiny_world)
    actor = make_actor(GCNPolicyNet(class_vectors(list(Ontology.load("paper").classes))))
    with torch.no_grad():
        ro = env.rollout(env.budget, actor, break_when_all_done=True)
    done, reward = ro["next", K.DONE], ro["next", K.REWARD]
    done = done.clone()
    done[:, -1] = True  # a row still running at the budget ends there (reward2go ends the last trajectory there too)
    valid = valid_steps(done)
    assert not valid.all()  # some episodes end early: padding is present
    torch.testing.assert_close(reward_to_go(reward, valid, 0.9)[valid], reward2go(reward, done, 0.9).squeeze(-1)[valid])
    stats = episode_stats(ro)
    torch.testing.assert_close(stats["return"], reward_to_go(reward, valid, 1.0)[:, 0])
    assert stats["steps"].tolist() == valid.sum(1).tolist()
    assert stats["success"].tolist() == (stats["return"] > 0).tolist()
