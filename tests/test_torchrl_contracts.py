"""SemanticMapEnv with TorchRL's stock parts: specs, batched envs, ActionMask, collectors, seeding, transforms."""

import pickle

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import ActionMask, ParallelEnv, SerialEnv, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.envs import AgentStackEnv
from keys_rl.envs.specs import MapBank, NodeActionSpec, PartialResetActionMask
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.nn import build_actor


class Factory:
    """A picklable env factory (ParallelEnv sends it to its workers)."""

    def __init__(self, world, **kw):
        self.world, self.kw = world, kw

    def __call__(self):
        return SemanticMapEnv(world=self.world, **self.kw)


def test_action_spec_carries_the_mask(tiny_world):
    env = SemanticMapEnv(batch_size=3, world=tiny_world)
    td = env.reset()
    for _ in range(4):
        assert torch.equal(env.action_spec.mask, td[K.ACTION_MASK])
        td = env.step(env.rand_action(td))["next"]


def test_no_rand_action_override():
    assert "rand_action" not in vars(SemanticMapEnv)  # TorchRL's own, from the masked spec


def _allowed(td):
    return bool(td[K.ACTION_MASK].gather(-1, td[K.ACTION][..., None]).all())


@pytest.mark.parametrize("form", ["env", "action_mask", "serial+mask", "lenient serial"])
def test_check_env_specs_forms(tiny_world, form):
    f = Factory(tiny_world, batch_size=2, env_id=[0, 1])
    env = {"env": f, "action_mask": lambda: TransformedEnv(f(), ActionMask()),
           "serial+mask": lambda: TransformedEnv(SerialEnv(2, f), PartialResetActionMask()),
           "lenient serial": lambda: SerialEnv(2, Factory(tiny_world, batch_size=2, validate_actions=False))}[form]()
    check_env_specs(env, seed=0, break_when_any_done=False)
    td = env.rollout(40, break_when_any_done=False)  # past several (partial) resets
    assert td["next", K.DONE].sum() > 4
    if form != "lenient serial":  # the mask is followed: every random action is allowed
        assert _allowed(td)


def test_stock_action_mask_on_batched_env_stops_at_partial_reset(tiny_world):
    """TorchRL's ActionMask copies a batched env's partial-reset output whole: the rows that were not reset hold
    zeros (or their worker's last reset), so a random action fails after the first done (docs/env.md). If this
    test fails, TorchRL fixed it: update docs/env.md."""
    env = TransformedEnv(SerialEnv(2, Factory(tiny_world, batch_size=2)), ActionMask())
    assert _allowed(env.rollout(40, break_when_any_done=True))  # fine up to the first done
    with pytest.raises(KeysRLError, match="masked out|allows no action"):
        env.rollout(40, break_when_any_done=False)


def test_bare_batched_env_spec_has_no_mask(tiny_world):
    """A batched env's own action spec is expanded from its sub-envs' (mask dropped) and no step updates it."""
    env = SerialEnv(2, Factory(tiny_world, batch_size=2))
    assert isinstance(env.action_spec, NodeActionSpec) and env.action_spec.mask is None
    with pytest.raises(KeysRLError, match="masked out"):
        env.rollout(12, break_when_any_done=False)


def test_partial_reset_action_mask_keeps_rows(tiny_world):
    """After a partial reset the spec holds each row's current mask: the reset rows' new one, the others' last."""
    env = TransformedEnv(SerialEnv(2, Factory(tiny_world, batch_size=2)), PartialResetActionMask())
    td = env.reset()
    partial = 0
    for _ in range(40):
        td, td_next = env.step_and_maybe_reset(env.rand_action(td))
        done = td["next", K.DONE].squeeze(-1)
        partial += int(done.any() and not done.all())
        assert torch.equal(env.action_spec.mask, td_next[K.ACTION_MASK])
        td = td_next
    assert partial > 0


@pytest.mark.slow
def test_parallel_env(tiny_world):
    env = TransformedEnv(ParallelEnv(2, Factory(tiny_world, batch_size=2), mp_start_method="spawn"),
                         PartialResetActionMask())
    try:
        env.set_seed(3)
        check_env_specs(env, break_when_any_done=False)
        td = env.rollout(30, break_when_any_done=False)
        assert _allowed(td) and td["next", K.DONE].sum() > 4
        assert not torch.equal(td[0, :, 0][K.TARGET], td[1, :, 0][K.TARGET]) or not torch.equal(
            td[0, 0, "next", "reward"], td[1, 0, "next", "reward"])
        collector = Collector(env, None, frames_per_batch=40, total_frames=80)
        assert all(_allowed(batch) for batch in collector)
        collector.shutdown()
    finally:
        env.close(raise_if_closed=False)


@pytest.mark.parametrize("batched", [False, True])
def test_collector_random_policy(tiny_world, batched):
    """``Collector(env, None)``: TorchRL's RandomPolicy clones the action spec once; the clone follows the env's
    mask (NodeActionSpec), so every action is allowed (validate_actions stays on)."""
    f = Factory(tiny_world, batch_size=4)
    env = TransformedEnv(SerialEnv(2, f), PartialResetActionMask()) if batched else f()
    collector = Collector(env, None, frames_per_batch=80, total_frames=240)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 3 and all(_allowed(b) for b in batches)
    counts = torch.cat([b["next", K.GOAL_COUNT] for b in batches])
    assert (counts >= 1).all() and (counts <= 10).all() and torch.cat([b["next", K.DONE] for b in batches]).any()


def _actions(env, steps=12):
    return env.rollout(steps, break_when_any_done=False)[K.ACTION]


def test_rand_action_uses_the_env_generator(tiny_world):
    """Random actions come from the env's own generator: the seed fixes them, torch's global RNG is untouched."""
    kw = dict(batch_size=3, env_id=[0, 1], world=tiny_world)
    torch.manual_seed(0)
    state = torch.get_rng_state()
    a = _actions(SemanticMapEnv(seed=4, **kw))
    assert torch.equal(torch.get_rng_state(), state)  # the global generator drew nothing
    torch.manual_seed(123)  # (it does not matter)
    assert torch.equal(_actions(SemanticMapEnv(seed=4, **kw)), a)
    assert not torch.equal(_actions(SemanticMapEnv(seed=5, **kw)), a)
    used = SemanticMapEnv(seed=0, **kw)
    _actions(used)
    used.set_seed(4)  # reseeds the action generator in place (copies of the spec follow)
    assert torch.equal(_actions(used), a)
    batched = [_actions(TransformedEnv(SerialEnv(2, Factory(**kw, seed=4)), PartialResetActionMask()))
               for _ in range(2)]
    assert torch.equal(*batched)  # a batched env draws from its factory's env's generator (docs/env.md)


def test_rand_is_uniform_over_allowed_actions():
    mask = torch.zeros(2, 30, dtype=torch.bool)
    mask[0, [1, 5, 6, 29]] = True
    mask[1, :20] = True
    spec = NodeActionSpec(30, shape=(2,), mask=mask, generator=torch.Generator().manual_seed(0))
    draws = spec.rand((4000,))
    assert draws.shape == (4000, 2) and draws.dtype == torch.long
    for row in range(2):
        counts = torch.bincount(draws[:, row], minlength=30)
        assert torch.equal(counts > 0, mask[row])  # every allowed action appears, masked ones never
        allowed = counts[mask[row]].float()
        assert allowed.min() > 0.75 * allowed.mean()  # (4000 / 20 = 200 per action: far from the bound)
    with pytest.raises(KeysRLError, match="allows no action"):
        NodeActionSpec(3, shape=(1,), mask=torch.zeros(1, 3, dtype=torch.bool)).rand()


def test_node_action_spec_survives_torchrl_operations():
    g = torch.Generator().manual_seed(1)
    mask = torch.tensor([[True, False, True, False], [False, False, False, True]])
    spec = NodeActionSpec(4, shape=(2,), mask=mask, generator=g)
    clone = spec.clone()
    assert clone == spec and clone.generator is g
    spec.update_mask(~mask)
    assert torch.equal(clone.mask, ~mask)  # the clone follows (what RandomPolicy and TransformedEnv hold)
    for other in (spec.expand(3, 2), spec[0], spec.unsqueeze(0), spec.to(torch.int32), spec.unbind(0)[1],
                  spec.expand(3, 2).reshape(6)):
        assert isinstance(other, NodeActionSpec) and other.generator is g, other
    copy = pickle.loads(pickle.dumps(spec))  # (ParallelEnv) a copy with the generator's state
    assert isinstance(copy, NodeActionSpec) and copy == spec and copy.generator is not g
    assert torch.equal(copy.rand((50,)), spec.rand((50,)))
    free = NodeActionSpec(4, shape=(2,), generator=torch.Generator().manual_seed(0))
    assert torch.equal(free.rand(), NodeActionSpec(4, shape=(2,), generator=torch.Generator().manual_seed(0)).rand())


def test_project_uses_the_generator():
    mask = torch.tensor([[True, False, True, False], [False, False, False, True]])
    spec = NodeActionSpec(4, shape=(2,), mask=mask, generator=torch.Generator().manual_seed(0))
    state = torch.get_rng_state()
    out = spec.project(torch.tensor([1, 3]))
    assert torch.equal(torch.get_rng_state(), state)
    assert out[0].item() in (0, 2) and out[1].item() == 3 and bool(spec.is_in(out))


def test_masked_out_action_is_a_wasted_goal(tiny_world):
    env = SemanticMapEnv(batch_size=1, world=tiny_world, validate_actions=False)
    td = env.reset()
    landmark = int((~td[K.POSE_MASK][0]).nonzero()[0])
    out = env.step(td.set(K.ACTION, torch.tensor([landmark])))["next"]
    assert float(out[K.REWARD]) == 0 and int(out[K.GOAL_COUNT]) == 1
    assert torch.equal(out[K.ACTION_MASK], td[K.ACTION_MASK])


@pytest.mark.parametrize("batch_size", [8, [8], (8,), torch.Size([8])])
def test_batch_size_forms(tiny_world, batch_size):
    env = SemanticMapEnv(batch_size=batch_size, world=tiny_world)
    assert env.batch_size == torch.Size([8]) and env.reset()[K.TARGET].shape == (8,)


@pytest.mark.parametrize("batch_size", [[2, 3], 0, [0], True, 2.0])
def test_bad_batch_sizes(tiny_world, batch_size):
    with pytest.raises(ConfigError, match="env.batch_size"):
        SemanticMapEnv(batch_size=batch_size, world=tiny_world)


def _first(env):
    td = env.reset()
    return td[K.TARGET].clone(), env.step(env.rand_action(td))["next", K.REWARD].clone()


def test_serial_env_seeds_each_sub_env(tiny_world):
    """Sub-envs of one factory play distinct episodes after set_seed; the same seed gives the same numbers."""
    def targets(seed):
        env = SerialEnv(2, Factory(tiny_world, batch_size=16, seed=0))
        env.set_seed(seed)
        td = env.reset()
        return td[K.TARGET], td[K.ACTION_MASK]

    a, b = targets(3), targets(3)
    assert torch.equal(a[0], b[0])
    assert not torch.equal(a[0][0], a[0][1])  # the two workers drew different targets
    assert not torch.equal(targets(4)[0], a[0])


def test_set_seed_draws_anew(tiny_world):
    """After set_seed(s), the env plays what a fresh env of seed s plays (also after earlier episodes)."""
    used = SemanticMapEnv(batch_size=4, env_id=[0, 1, 2], world=tiny_world, seed=0)
    for _ in range(3):
        used.reset()
    used.set_seed(7)
    fresh = SemanticMapEnv(batch_size=4, env_id=[0, 1, 2], world=tiny_world, seed=7)
    for _ in range(3):
        x, y = used.reset(), fresh.reset()
        assert torch.equal(x[K.TARGET], y[K.TARGET]) and torch.equal(x[K.NODE_CLASS], y[K.NODE_CLASS])
        assert torch.equal(used.current_env_ids, fresh.current_env_ids)
    assert torch.equal(used._rng.get_state(), fresh._rng.get_state())


@pytest.mark.parametrize("seed", [None, True, 1.5, "0"])
def test_a_seed_that_is_no_int_is_refused_and_leaves_torch_rng(tiny_world, seed):
    """An env's episodes are those of its seed: None (which would draw one at random) and non-integers are refused,
    at construction and in set_seed, without touching torch's generator."""
    with pytest.raises(ConfigError, match="seed=.*expected an integer"):
        SemanticMapEnv(batch_size=2, world=tiny_world, seed=seed)
    env = SemanticMapEnv(batch_size=2, world=tiny_world)
    torch.manual_seed(0)
    with pytest.raises(ConfigError, match="set_seed"):
        env.set_seed(seed)
    after = torch.rand(3)
    torch.manual_seed(0)
    assert torch.equal(after, torch.rand(3))


def test_step_counter_composes(tiny_world):
    """TorchRL's StepCounter owns "step_count"; the env's own count is "goal_count", and both stay right."""
    env = TransformedEnv(SemanticMapEnv(batch_size=3, world=tiny_world, budget=4), StepCounter())
    assert K.GOAL_COUNT in env.observation_spec.keys() and "step_count" in env.observation_spec.keys()
    td = env.rollout(4, break_when_any_done=False)
    goals, steps = td["next", K.GOAL_COUNT], td["next", "step_count"]
    live = ~torch.cat([torch.zeros_like(td["next", K.DONE][:, :1]), td["next", K.DONE][:, :-1]], 1).cumsum(1).bool()
    assert torch.equal(goals[live], steps[live])  # the same count while an episode runs
    assert torch.equal(goals[:, 0], torch.ones(3, 1, dtype=torch.long))


def test_compact_round_trip(tiny_world):
    """Compact observations + MapBank equal the full observations, root and "next", also from a replay buffer."""
    kw = dict(batch_size=4, env_id=[0, 1, 2], world=tiny_world, seed=5)
    full, compact = SemanticMapEnv(**kw), SemanticMapEnv(compact=True, **kw)
    assert K.MAP_ID in compact.observation_spec.keys() and K.EDGE_INDEX not in compact.observation_spec.keys()
    check_env_specs(SemanticMapEnv(compact=True, **kw))
    torch.manual_seed(0)
    a = full.rollout(25, break_when_any_done=False)
    torch.manual_seed(0)
    b = compact.rollout(25, break_when_any_done=False)
    assert K.EDGE_INDEX not in b.keys()
    rb = ReplayBuffer(storage=LazyTensorStorage(200))
    rb.extend(b.reshape(-1))
    stored = rb[:]
    MapBank(compact.map_bank)(stored)
    MapBank(compact.map_bank, ("next", K.MAP_ID))(stored)
    flat = a.reshape(-1)
    for key in (*K.POLICY_KEYS, K.GOAL_COUNT, ("next", K.EDGE_INDEX), ("next", K.NODE_CLASS), ("next", K.TARGET)):
        assert torch.equal(stored[key], flat[key]), key


def test_compact_needs_fixed_layouts(tiny_world):
    with pytest.raises(ConfigError, match="env.compact"):
        SemanticMapEnv(world=tiny_world, fresh_layouts=True, compact=True)


def test_stack_current_env_ids(tiny_world):
    """Each row's id names the environment whose map the row shows, and follows the rows across resets."""
    members = [SemanticMapEnv(batch_size=3, env_id=[i, i + 3], world=tiny_world, seed=i) for i in (0, 1)]
    stack = AgentStackEnv(members)
    maps = {i: m.map_bank[K.NODE_CLASS][k] for m in members for k, i in enumerate(m.env_ids)}
    ids = []
    for _ in range(2):
        td = stack.reset()
        ids.append(stack.current_env_ids.tolist())
        shown = td[K.NODE_CLASS].reshape(len(ids[-1]), -1)
        assert all(torch.equal(shown[row], maps[i]) for row, i in enumerate(ids[-1]))
    # row r of a member plays episode e on its id (r + 3 e) % 2: the ids alternate between resets
    assert ids == [[0, 3, 0, 1, 4, 1], [3, 0, 3, 4, 1, 4]]


def test_map_bank_module_moves_and_indexes(tiny_world):
    env = SemanticMapEnv(batch_size=2, env_id=[0, 1], world=tiny_world, compact=True)
    td = TensorDict({K.MAP_ID: torch.tensor([[1, 0, 1]])}, [1, 3])
    out = MapBank(env.map_bank)(td)
    assert out[K.EDGE_INDEX].shape[:2] == (1, 3) and torch.equal(out[K.NODE_CLASS][0, 1], env.map_bank[K.NODE_CLASS][0])


def test_compact_policy_keeps_frames_compact(tiny_world):
    env = SemanticMapEnv(batch_size=3, env_id=[0, 1], world=tiny_world, compact=True)
    actor = build_actor({"gcn_channels": [16], "mlp_channels": [16]}, None, env.ontology)
    policy = TensorDictSequential(MapBank(env.map_bank), actor, selected_out_keys=[K.ACTION, K.SAMPLE_LOG_PROB])
    td = env.rollout(10, policy, break_when_any_done=False)
    assert K.EDGE_INDEX not in td.keys(True) and ("next", K.EDGE_INDEX) not in td.keys(True)
    assert td[K.ACTION_MASK].gather(-1, td[K.ACTION][..., None]).all()
