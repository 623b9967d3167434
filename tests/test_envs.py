import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from keys_rl import SemanticMapEnv
from keys_rl.envs import poses_seeing
from keys_rl import keys as K
from keys_rl.errors import ConfigError, KeysRLError


def make(tiny_world, **kw):
    kw.setdefault("world", tiny_world)
    return SemanticMapEnv(**kw)


@pytest.mark.parametrize("batch", [1, 3])
@pytest.mark.parametrize("privileged", [False, True])
def test_check_env_specs(tiny_world, batch, privileged):
    check_env_specs(make(tiny_world, batch_size=batch, privileged=privileged))


def test_default_env_is_paper_environment_0():
    env = SemanticMapEnv()
    assert env.batch_size == (1,) and env.env_ids == [0] and env.budget == 10
    td = env.reset()
    assert td[K.NODE_CLASS].shape == (1, 1500)
    assert env.ontology.classes[int(td[K.TARGET])] in env.ontology.targets


def test_episode_semantics(tiny_world):
    """Reward 1 iff the chosen pose sees the target; terminated on success, truncated at the budget."""
    torch.manual_seed(0)
    env = make(tiny_world, batch_size=64, budget=5, privileged=True, seed=1)
    td = env.reset()
    assert (td[K.ORACLE_PROB].amax(-1) > 0).all()  # the target exists in every map
    done = torch.zeros(64, 1, dtype=torch.bool)
    for step in range(5):
        a = env.rand_action(td)
        found = env._state["found"].gather(1, a[K.ACTION][:, None])
        visible = td[K.ORACLE_PROB].gather(1, a[K.ACTION][:, None]) > 0
        out = env.step(a)["next"]
        live = ~done  # rows whose episode is still running
        assert torch.equal(out[K.REWARD].bool(), found)
        assert not (found & ~visible & live).any()  # a hit needs a landmark that may hold the target
        assert torch.equal(out[K.TERMINATED], found)
        assert torch.equal(out[K.TRUNCATED][live], (~found & torch.tensor(step == 4))[live])
        assert torch.equal(out[K.DONE], out[K.TERMINATED] | out[K.TRUNCATED])
        assert (out[K.STEP_COUNT] == step + 1).all()
        done |= out[K.DONE]
        td = out
    assert done.all()


def test_masks_never_violated(tiny_world):
    torch.manual_seed(0)
    env = make(tiny_world, batch_size=8, seed=0)
    td = env.rollout(40, break_when_any_done=False)  # auto-resets inside
    mask, action = td[K.ACTION_MASK], td[K.ACTION]
    assert mask.gather(-1, action[..., None]).all()
    assert (mask & ~td[K.POSE_MASK]).sum() == 0  # landmarks never allowed
    assert mask.any(-1).all()  # never an empty row
    # visited poses are masked within an episode
    steps = td[K.STEP_COUNT].squeeze(-1)
    for b in range(8):
        for t in range(1, 40):
            if steps[b, t] > 0:
                assert not td[K.ACTION_MASK][b, t, action[b, t - 1]]


def test_masked_action_is_a_clear_error(tiny_world):
    env = make(tiny_world, batch_size=2)
    td = env.reset()
    landmark = torch.tensor([tiny_world["num_poses"]] * 2)  # first landmark slot
    with pytest.raises(KeysRLError, match="masked out"):
        env.step(td.set(K.ACTION, landmark))


def test_partial_reset_keeps_other_rows(tiny_world):
    env = make(tiny_world, batch_size=2, budget=10, seed=3)
    td = env.reset()
    out = env.step(env.rand_action(td))["next"]
    target_before = out[K.TARGET].clone()
    out.set("_reset", torch.tensor([[True], [False]]))
    td2 = env.reset(out)
    assert td2[K.STEP_COUNT].squeeze(-1).tolist() == [0, 1]
    assert td2[K.TARGET][1] == target_before[1]
    assert td2[K.ACTION_MASK][0].sum() == tiny_world["num_poses"]  # row 0 starts over
    assert td2[K.ACTION_MASK][1].sum() == tiny_world["num_poses"] - 1


def test_same_seed_same_rollout(tiny_world):
    rolls = []
    for _ in range(2):
        torch.manual_seed(5)
        env = make(tiny_world, batch_size=4, seed=11, fresh_layouts=True)
        rolls.append(env.rollout(25, break_when_any_done=False))
    for key in (K.NODE_CLASS, K.EDGE_INDEX, K.TARGET, K.ACTION, ("next", K.REWARD)):
        assert torch.equal(rolls[0][key], rolls[1][key])
    other = make(tiny_world, batch_size=4, seed=12, fresh_layouts=True).reset()
    assert not torch.equal(other[K.NODE_CLASS], rolls[0][K.NODE_CLASS][:, 0])


def test_fixed_layout_vs_fresh_layouts(tiny_world):
    env = make(tiny_world, batch_size=3, env_id=4)
    a, b = env.reset(), env.reset()
    assert torch.equal(a[K.NODE_CLASS], b[K.NODE_CLASS]) and (a[K.NODE_CLASS][0] == a[K.NODE_CLASS][1]).all()
    fresh = make(tiny_world, batch_size=3, env_id=4, fresh_layouts=True)
    c, d = fresh.reset(), fresh.reset()
    assert not torch.equal(c[K.NODE_CLASS], d[K.NODE_CLASS])


def test_several_ids_round_robin(tiny_world):
    env = make(tiny_world, batch_size=4, env_id=[10, 11])
    layouts = {i: env._layouts[j][K.NODE_CLASS] for j, i in enumerate(env.env_ids)}
    td = env.reset()
    assert torch.equal(td[K.NODE_CLASS][0], layouts[10]) and torch.equal(td[K.NODE_CLASS][1], layouts[11])


def test_unseen_targets(tiny_world):
    env = make(tiny_world, batch_size=16, targets="unseen")
    names = {env.ontology.classes[int(t)] for t in env.reset()[K.TARGET]}
    assert names and names <= set(env.ontology.unseen_targets)


def test_works_with_collector(tiny_world):
    from torchrl.collectors import Collector

    from tensordict.nn import TensorDictModule
    from torchrl.modules import MaskedCategorical, ProbabilisticActor

    env = make(tiny_world, batch_size=4)
    uniform = TensorDictModule(lambda m: torch.zeros(m.shape), in_keys=[K.ACTION_MASK], out_keys=[K.LOGITS])
    policy = ProbabilisticActor(
        uniform, in_keys={"logits": K.LOGITS, "mask": K.ACTION_MASK}, distribution_class=MaskedCategorical
    )
    collector = Collector(env, policy=policy, frames_per_batch=40, total_frames=80)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].batch_size == (4, 10)
    assert batches[0][K.ACTION_MASK].gather(-1, batches[0][K.ACTION][..., None]).all()


def test_bad_arguments():
    with pytest.raises(ConfigError, match="batch_size"):
        SemanticMapEnv(batch_size=0)
    with pytest.raises(ConfigError, match="budget"):
        SemanticMapEnv(budget=0)
    with pytest.raises(ConfigError, match="env.id"):
        SemanticMapEnv(env_id=-1)
    with pytest.raises(KeysRLError, match="target set"):
        SemanticMapEnv(targets="all")


def test_spawn_sampler_matches_naive_joint_sampling(tiny_world):
    """The env's three-step sampler has the law of: spawn every target everywhere, pick a present one."""
    env = make(tiny_world, batch_size=4000, env_id=2, seed=0)
    td = env.reset()
    lay, P = env._layouts[0], env._models[0]
    T = env._target_ids
    cls = lay[K.NODE_CLASS].clone()
    cls[lay[K.POSE_MASK]] = 0
    g = torch.Generator().manual_seed(1)
    prob = P[T][:, cls]  # [T, N]
    spawned = torch.rand((4000, *prob.shape), generator=g) < prob
    present = spawned.any(-1)
    choice = torch.multinomial(present.float(), 1, generator=g).squeeze(-1)
    naive_freq = torch.bincount(choice, minlength=len(T)).float() / 4000
    env_choice = (td[K.TARGET][:, None] == T).float().argmax(-1)
    env_freq = torch.bincount(env_choice, minlength=len(T)).float() / 4000
    assert (naive_freq - env_freq).abs().max() < 0.035
    # given the target, the number of poses that see an instance agrees in the mean
    found = env._state["found"].sum(-1).float()
    for t in naive_freq.topk(3).indices:
        naive = torch.stack([poses_seeing(lay[None], s[None])[0].sum() for s in spawned[choice == t][:300, t]])
        mine = found[env_choice == t]
        assert abs(naive.float().mean() - mine.mean()) < 0.25 * naive.float().mean() + 0.3, (t, naive, mine)


def test_custom_layouts_hook(tiny_world):
    from keys_rl.world import WorldConfig, generate_layouts

    onto = SemanticMapEnv(world=tiny_world).ontology
    lay = generate_layouts(1, WorldConfig(**tiny_world), onto, torch.Generator().manual_seed(9))
    env = SemanticMapEnv(batch_size=2, env_id=[0, 1], layouts=lay, world=tiny_world)
    td = env.reset()
    assert torch.equal(td[K.NODE_CLASS][0], lay[K.NODE_CLASS][0]) and torch.equal(td[K.NODE_CLASS][1], lay[K.NODE_CLASS][0])
    with pytest.raises(ConfigError, match="fresh_layouts"):
        SemanticMapEnv(layouts=lay, fresh_layouts=True, world=tiny_world)
    bad = lay.clone()
    bad[K.NODE_CLASS][0, -1] = len(onto.classes) + 3
    with pytest.raises(KeysRLError, match="does not define"):
        SemanticMapEnv(layouts=bad, world=tiny_world)


def test_a_fixed_map_that_cannot_hold_any_target_is_refused_when_the_env_is_built(tiny_world):
    """The check runs once per environment id at construction (not at every reset), with the same message."""
    from keys_rl.world import WorldConfig, generate_layouts

    onto = SemanticMapEnv(world=tiny_world).ontology
    lay = generate_layouts(1, WorldConfig(**tiny_world), onto, torch.Generator().manual_seed(9))
    SemanticMapEnv(layouts=lay, world=tiny_world).reset()  # as generated: fine
    bad = lay.clone()
    landmarks = bad[K.NODE_MASK] & ~bad[K.POSE_MASK]
    microwave = onto.classes.index("microwave")  # holds no seen target
    bad[K.NODE_CLASS] = torch.where(landmarks, microwave, bad[K.NODE_CLASS])
    with pytest.raises(KeysRLError, match="cannot hold any seen target class"):
        SemanticMapEnv(layouts=bad, world=tiny_world)


def test_privileged_subset_writes_only_the_requested_scores_with_the_same_values(tiny_world):
    full = SemanticMapEnv(batch_size=4, seed=1, world=tiny_world, privileged=True)
    part = SemanticMapEnv(batch_size=4, seed=1, world=tiny_world, privileged=[K.ORACLE_PROB])
    torch.manual_seed(0)
    a = full.rollout(5, break_when_all_done=False)
    torch.manual_seed(0)
    b = part.rollout(5, break_when_all_done=False)
    assert K.ORACLE_PAPER not in b.keys() and K.ORACLE_PAPER in a.keys()
    assert torch.equal(a[K.ORACLE_PROB], b[K.ORACLE_PROB])
    with pytest.raises(ConfigError, match="subset"):
        SemanticMapEnv(batch_size=1, world=tiny_world, privileged=["oracle_probs"])


@pytest.mark.parametrize("mask_visited", [True, False])
def test_a_map_with_fewer_poses_than_the_budget_truncates_when_every_pose_is_visited(mask_visited):
    world = dict(num_poses=4, landmarks_min=2, landmarks_max=3, max_visibility=2, edges_per_landmark=2)
    env = SemanticMapEnv(batch_size=16, seed=0, world=world, budget=10, mask_visited=mask_visited)
    obs, steps = env.reset(), []
    for _ in range(10):  # step on after the episodes end (as a wave does): no reset
        step = env.step(env.rand_action(obs))
        steps.append(step.clone())
        obs = step["next"].exclude("reward")
    td = torch.stack(steps, 1)
    done, term = td["next", "done"].squeeze(-1), td["next", "terminated"].squeeze(-1)
    first = done.long().argmax(1)  # the step each episode ends
    assert bool(done.any(1).all())
    mask = td["action_mask"]
    assert bool(mask.any(-1).all())  # the mask is never empty, not even after every pose is visited
    assert bool(mask.gather(-1, td["action"][..., None]).all())
    if mask_visited:  # without a success, an episode ends exactly when its 4 poses are visited
        failed = ~term.any(1)
        assert bool((first[failed] == 3).all())
        # until then every goal is a new pose
        for b in range(16):
            actions = td["action"][b, : first[b] + 1]
            assert actions.unique().numel() == actions.numel()
