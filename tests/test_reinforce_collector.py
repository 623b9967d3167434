"""Tests of ReinforceLoss on what TorchRL collectors yield (keys_rl.objectives.trajectories): rows holding several
episodes or starting mid-episode are split into episodes, every frame of every episode that starts and ends in the
batch is used, the others are counted, and batches that cannot be read as episodes are refused with a message."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.collectors.utils import split_trajectories
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.objectives.value.functional import reward2go

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.errors import KeysRLError
from keys_rl.nn import GCNPolicyNet, make_actor
from keys_rl.objectives import ReinforceLoss
from keys_rl.objectives.trajectories import check_episode_rows, split_episodes

BUDGET, ROWS, T = 4, 2, 9  # frames_per_batch = ROWS * T: rows hold several episodes, later batches start mid-episode


def collect(tiny_world, vectors, batches=2, init_tracker=False, seed=0):
    """``batches`` consecutive [ROWS, T] batches of a stock Collector on a tiny env, and the actor."""
    torch.manual_seed(seed)
    env = SemanticMapEnv(batch_size=ROWS, seed=seed, world=tiny_world, budget=BUDGET)
    env = TransformedEnv(env, InitTracker()) if init_tracker else env
    actor = make_actor(GCNPolicyNet(vectors))
    collector = Collector(env, actor, frames_per_batch=ROWS * T, total_frames=batches * ROWS * T,
                          auto_register_policy_transforms=False)
    out = [b.clone() for b in collector]
    collector.shutdown()
    return actor, out


def reference_episodes(batch):
    """By hand, frame by frame: the flat frame ids of each episode of the batch that starts in it and ends with done."""
    B, T_ = batch.shape
    done, step = batch["next", K.DONE].reshape(B, T_), batch[K.GOAL_COUNT].reshape(B, T_)
    episodes = []
    for b in range(B):
        current = None
        for t in range(T_):
            if step[b, t] == 0:
                current = []  # a fresh episode
            if current is not None:
                current.append(b * T_ + t)
            if done[b, t]:
                if current is not None:
                    episodes.append(current)
                current = None
    return episodes


def reference_loss(actor, batch, episodes, gamma, baseline):
    """The REINFORCE objective of the episodes, from the actor's distribution and reward2go, one episode at a time."""
    flat = batch.reshape(-1)
    returns, log_probs = [], []
    for frames in episodes:
        ep = flat[torch.tensor(frames)]
        done = torch.zeros(len(frames), 1, dtype=torch.bool)
        done[-1] = True
        returns.append(reward2go(ep["next", K.REWARD].reshape(-1, 1), done, gamma).reshape(-1))
        log_probs.append(actor.get_dist(ep.copy()).log_prob(ep[K.ACTION]))
    total = 0.0
    for e, (g, lp) in enumerate(zip(returns, log_probs)):
        for t in range(len(g)):
            others = [r[t] for k, r in enumerate(returns) if k != e and len(r) > t]
            beta = sum(others) / len(others) if baseline == "batch_mean" and others else 0.0
            total = total - (g[t] - beta) * lp[t]
    return total / len(episodes)


@pytest.mark.parametrize("baseline", ["none", "batch_mean"])
def test_a_collector_batch_uses_every_frame_of_its_complete_episodes(tiny_world, vectors, baseline):
    actor, batches = collect(tiny_world, vectors)
    loss = ReinforceLoss(actor, gamma=0.9, baseline=baseline)
    for k, batch in enumerate(batches):
        episodes = reference_episodes(batch)
        used = sum(len(e) for e in episodes)
        assert not bool(batch[K.DONE].any())  # the policy's done input: a collector resets done rows first
        assert episodes and used < batch.numel()  # something is dropped: an unfinished end, an earlier episode's end
        if k:  # a later batch: some row starts mid-episode
            assert bool((batch[K.GOAL_COUNT][:, 0] > 0).any())
        out = loss(batch)
        assert out["episodes"].item() == len(episodes) and out["frames_dropped"].item() == batch.numel() - used
        torch.testing.assert_close(out["loss_objective"], reference_loss(actor, batch, episodes, 0.9, baseline))
        static = ReinforceLoss(actor, gamma=0.9, baseline=baseline, episode_static=True)(batch)
        torch.testing.assert_close(static["loss_objective"], out["loss_objective"])  # each episode's first step


def test_init_tracker_marks_the_starts_as_the_step_counter_does(tiny_world, vectors):
    actor, (batch,) = collect(tiny_world, vectors, batches=1, init_tracker=True)
    assert K.IS_INIT in batch.keys()
    loss = ReinforceLoss(actor)
    out = loss(batch)
    no_counter = loss(batch.exclude(K.GOAL_COUNT, ("next", K.GOAL_COUNT)))
    assert out["episodes"].item() == len(reference_episodes(batch)) == no_counter["episodes"].item()
    torch.testing.assert_close(out["loss_objective"], no_counter["loss_objective"])


def test_split_episodes_finds_torchrl_s_split_trajectories(tiny_world, vectors):
    _, batches = collect(tiny_world, vectors)
    for batch in batches:
        mine, _ = split_episodes(batch)
        theirs = split_trajectories(batch, trajectory_key=K.TRAJ_IDS)
        mask = theirs[K.TRAJ_IDS[0], "mask"]
        # theirs: every piece; the kept ones start with step 0 and end with done
        whole = [i for i in range(theirs.shape[0]) if theirs[K.GOAL_COUNT][i, 0].item() == 0
                 and theirs["next", K.DONE][i][mask[i]][-1].item()]
        assert len(whole) == mine.shape[0]
        for e, i in enumerate(whole):
            n = int(mask[i].sum())
            for key in (K.ACTION, ("next", K.REWARD), K.TRAJ_IDS, K.NODE_CLASS):
                assert torch.equal(mine[key][e, :n], theirs[key][i, :n])
            assert bool(mine["next", K.DONE][e, n - 1:].all())  # padded after done, as rollout_episodes pads


def test_rows_that_are_not_whole_episodes_are_refused_without_trajectory_ids(tiny_world, vectors):
    actor, (first, second) = collect(tiny_world, vectors)
    loss = ReinforceLoss(actor)
    with pytest.raises(KeysRLError, match="go on after their first done"):  # rows start at a reset: several episodes
        loss(first.exclude(K.TRAJ_IDS))
    with pytest.raises(KeysRLError, match="start mid-episode"):
        loss(second.exclude(K.TRAJ_IDS))
    # without any mark of an episode's first step, a row's first steps may continue an earlier episode: refused
    with pytest.raises(KeysRLError, match="InitTracker"):
        loss(second.exclude(K.GOAL_COUNT, ("next", K.GOAL_COUNT)))


def test_a_batch_with_no_whole_episode_is_refused():
    done = torch.tensor([[False, True, False]])
    batch = TensorDict({K.GOAL_COUNT: torch.tensor([[3, 4, 0]]), "next": {K.DONE: done}}, batch_size=[1, 3])
    with pytest.raises(KeysRLError, match="frames_per_batch"):
        split_episodes(batch)
    check_episode_rows(TensorDict({K.GOAL_COUNT: torch.tensor([[0, 1, 1]]), "next": {K.DONE: torch.tensor(
        [[False, True, True]])}}, batch_size=[1, 3]))  # whole-episode rows with padding pass


def test_replay_buffer_layout_in_the_message_works(tiny_world, vectors):
    actor, (batch, _) = collect(tiny_world, vectors)
    loss = ReinforceLoss(actor)
    with pytest.raises(ValueError, match=r"rb.add\(batch\)"):
        loss(batch.reshape(-1))
    rb = ReplayBuffer(storage=LazyTensorStorage(4))
    rb.add(batch)
    sample = rb.sample(3).reshape(-1, T)
    out = loss(sample)
    assert out["episodes"].item() == 3 * len(reference_episodes(batch))
