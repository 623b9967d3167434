"""Tests of keys_rl.objectives.ReinforceLoss: masking, baselines, gradient sign, keys (returns: test_returns.py)."""

import pytest
import torch
from tensordict import TensorDict

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.errors import ConfigError
from keys_rl.nn import GCNPolicyNet, make_actor
from keys_rl.objectives import ReinforceLoss, valid_steps

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def rollout_of(tiny_world, vectors, batch_size=8, seed=0, budget=10):
    torch.manual_seed(seed)
    env = SemanticMapEnv(batch_size=batch_size, seed=seed, world=tiny_world, budget=budget)
    actor = make_actor(GCNPolicyNet(vectors))
    with torch.no_grad():
        ro = env.rollout(budget, actor, break_when_all_done=True)
    return actor, ro


def test_batch_mean_baseline_is_leave_one_out_per_step():
    actor = make_actor(GCNPolicyNet(torch.zeros(3, 2)))
    loss = ReinforceLoss(actor, baseline="batch_mean")
    returns = torch.tensor([[1.0, 1.0], [0.0, 0.0], [0.5, 0.0]])
    valid = torch.tensor([[True, True], [True, False], [True, True]])
    returns = torch.where(valid, returns, 0.0)
    b = loss._baseline(returns, valid)
    torch.testing.assert_close(b[:, 0], torch.tensor([0.25, 0.75, 0.5]))
    assert (b[0, 1].item(), b[2, 1].item()) == (0.0, 1.0)  # step 1: only rows 0 and 2 run, each sees the other


def test_the_removed_running_mean_baseline_is_refused_by_name():
    actor = make_actor(GCNPolicyNet(torch.zeros(3, 2)))
    with pytest.raises(ConfigError, match="algo.baseline='running_mean'.*none, batch_mean.*removed in issue #31"):
        ReinforceLoss(actor, baseline="running_mean")


def test_padding_after_done_carries_no_weight(tiny_world, vectors):
    actor, ro = rollout_of(tiny_world, vectors, seed=2)  # a seed whose rollout has an episode ending early
    loss = ReinforceLoss(actor, gamma=0.9, baseline="batch_mean", entropy_coeff=0.1)
    ref = loss(ro)
    valid = valid_steps(ro["next", K.DONE])
    assert not valid.all()
    tampered = ro.clone()
    tampered["next", K.REWARD] = torch.where(valid[..., None], ro["next", K.REWARD], 5.0)
    tampered[K.ACTION_MASK] = torch.where(valid[..., None], ro[K.ACTION_MASK], ro[K.NODE_MASK] & ro[K.POSE_MASK])
    out = loss(tampered)
    for key in ("loss_objective", "loss_entropy"):
        torch.testing.assert_close(out[key], ref[key])


def test_episode_static_gives_the_same_loss_and_gradient(tiny_world, vectors):
    actor, ro = rollout_of(tiny_world, vectors, seed=2)
    grads = []
    for static in (False, True):
        actor.zero_grad()
        out = ReinforceLoss(actor, gamma=0.8, baseline="batch_mean", entropy_coeff=0.05, episode_static=static)(ro)
        (out["loss_objective"] + out["loss_entropy"]).backward()
        grads.append([p.grad.clone() for p in actor.parameters()])
        grads.append(out)
    torch.testing.assert_close(grads[1]["loss_objective"], grads[3]["loss_objective"])
    for a, b in zip(grads[0], grads[2]):
        torch.testing.assert_close(a, b, atol=1e-6, rtol=1e-5)


def _prob_of(actor, td, action):
    return actor.get_dist(td.select(*actor.in_keys, strict=False)).probs.gather(-1, action[..., None]).squeeze(-1)


@pytest.mark.parametrize("baseline", ["none", "batch_mean"])
def test_one_step_raises_probability_of_rewarded_actions(tiny_world, vectors, baseline):
    """Toy env with one goal per episode: after one SGD step the rewarded action is likelier;
    with the leave-one-out baseline the unrewarded one of the pair is less likely."""
    actor, ro = rollout_of(tiny_world, vectors, batch_size=32, seed=3, budget=1)
    reward = ro["next", K.REWARD].reshape(-1)
    win, lose = int(reward.argmax()), int(reward.argmin())
    assert reward[win] == 1 and reward[lose] == 0
    pair = ro[[win, lose]]
    before = _prob_of(actor, pair[:, 0], pair[:, 0][K.ACTION]).detach()
    opt = torch.optim.SGD(actor.parameters(), lr=1.0)
    ReinforceLoss(actor, baseline=baseline)(pair)["loss_objective"].backward()
    opt.step()
    after = _prob_of(actor, pair[:, 0], pair[:, 0][K.ACTION]).detach()
    assert after[0] > before[0]
    if baseline == "batch_mean":
        assert after[1] < before[1]
    else:  # no baseline: a zero-reward episode gives no gradient at all
        opt.zero_grad()
        ReinforceLoss(actor, baseline=baseline)(pair[1:])["loss_objective"].backward()
        assert all(p.grad is None or (p.grad == 0).all() for p in actor.parameters())


def test_set_keys_renames_inputs(tiny_world, vectors):
    actor, ro = rollout_of(tiny_world, vectors, seed=4)
    ref = ReinforceLoss(actor, gamma=0.9)(ro)
    renamed = ro.clone()
    renamed.rename_key_(("next", K.REWARD), ("next", "found"))
    renamed.rename_key_(("next", K.DONE), ("next", "over"))
    renamed.set("goal", renamed.get(K.ACTION))
    renamed.del_(K.ACTION)
    loss = ReinforceLoss(actor, gamma=0.9)
    with pytest.raises(KeyError):
        loss(renamed)
    loss.set_keys(reward="found", done="over", action="goal")
    assert loss.tensor_keys.reward == "found" and ("next", "found") in loss.in_keys
    torch.testing.assert_close(loss(renamed)["loss_objective"], ref["loss_objective"])
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(rewards="x")


def test_outputs_and_config_errors(tiny_world, vectors):
    actor, ro = rollout_of(tiny_world, vectors, seed=5)
    out = ReinforceLoss(actor)(ro)
    assert "loss_entropy" not in out.keys() and out["loss_objective"].shape == ()
    out = ReinforceLoss(actor, entropy_coeff=0.01)(ro)
    assert out["loss_entropy"].item() < 0 and out["entropy"].item() > 0
    for kw, field in (({"baseline": "mean"}, "algo.baseline"), ({"gamma": 1.5}, "train.gamma"),
                      ({"entropy_coeff": -1}, "algo.entropy_coeff")):
        with pytest.raises(ConfigError, match=field):
            ReinforceLoss(actor, **kw)
    with pytest.raises(ValueError, match=r"\[B, T\]"):
        ReinforceLoss(actor)(ro[:, 0])
    assert isinstance(out, TensorDict)


@pytest.mark.parametrize("path", ["episode", "episode_blocks", "per_step"])
@pytest.mark.parametrize("entropy_coeff", [0.0, 0.05])
def test_reinforce_log_prob_and_entropy_shortcut_equal_the_distribution_methods(tiny_world, vectors, entropy_coeff,
                                                                                path, monkeypatch):
    """Both shortcuts (per-episode normalisers by bmm, also in row blocks; fused softmax per valid step)
    against MaskedCategorical."""
    import keys_rl.masks as M
    from keys_rl.nn import make_actor
    from keys_rl.objectives import ReinforceLoss

    if path == "episode_blocks":  # masked_sums one row at a time (blocks, as for a large stack of agents)
        monkeypatch.setattr(M, "_CHUNK_BYTES", 1)

    torch.manual_seed(4)
    env = SemanticMapEnv(batch_size=8, seed=4, world=tiny_world, fresh_layouts=True)
    actor = make_actor(GCNPolicyNet(vectors))
    with torch.no_grad():
        ro = env.rollout(env.budget, actor, break_when_all_done=True)
    if path == "per_step":
        monkeypatch.setattr(ReinforceLoss, "_episode_log_prob_entropy", lambda *a: None)
    res = []
    for shortcut in (True, False):
        if not shortcut:
            def plain(self, td, valid, action, given=None):  # the network at every step, MaskedCategorical's methods
                dist = self.actor_network.get_dist(td.select(*self.actor_network.in_keys, strict=False)[valid])
                return dist.log_prob(action), dist.entropy()

            monkeypatch.setattr(ReinforceLoss, "_log_prob_entropy", plain)
        actor.zero_grad()
        out = ReinforceLoss(actor, gamma=0.9, baseline="batch_mean", entropy_coeff=entropy_coeff,
                            episode_static=True)(ro)
        sum(v for k, v in out.items() if k.startswith("loss_")).backward()
        res.append((out, [p.grad.clone() for p in actor.parameters()]))
    (a, ga), (b, gb) = res
    assert set(a.keys()) == set(b.keys())
    for key in a.keys():
        torch.testing.assert_close(a[key], b[key], rtol=1e-5, atol=1e-6)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)
    assert a["entropy"] > 0
