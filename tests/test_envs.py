import pytest
import torch
from torchrl.envs.utils import check_env_specs

from keys_rl import SemanticMapEnv, keys as K
from keys_rl.envs import poses_seeing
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
        assert (out[K.GOAL_COUNT] == step + 1).all()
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
    steps = td[K.GOAL_COUNT].squeeze(-1)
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
    assert td2[K.GOAL_COUNT].squeeze(-1).tolist() == [0, 1]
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
    extra = lay.clone()  # a landmark of a class outside the ontology (a map's extra class): kept, never a spawn site
    lm = int((lay[K.NODE_MASK] & ~lay[K.POSE_MASK])[0].nonzero()[0, 0])
    extra[K.NODE_CLASS][0, lm] = len(onto.classes) + 3
    env = SemanticMapEnv(batch_size=2, layouts=extra, world=tiny_world, privileged=True)
    td = env.reset()
    assert env.num_classes == len(onto.classes) + 4 and int(td[K.NODE_CLASS][0, lm]) == len(onto.classes) + 3
    assert env._spawner._bank_probs[0][..., lm].eq(0).all() and td[K.ORACLE_PROB].isfinite().all()
    check_env_specs(env)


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


@pytest.mark.parametrize("privileged,policy_kind", [(False, "cache"), (True, "cache"), (False, "random"),
                                                    (True, "short")])
def test_rollout_episodes_equals_env_rollout(tiny_world, vectors, privileged, policy_kind):
    from keys_rl.nn import EpisodeParamsCache, GCNPolicyNet, make_actor
    from keys_rl.envs.rollout import EPISODE_STATIC_KEYS, rollout_episodes

    env = SemanticMapEnv(batch_size=6, seed=0, world=tiny_world, fresh_layouts=True, privileged=privileged)
    static = (*EPISODE_STATIC_KEYS, K.LOGITS)  # the cache's logits are fixed within an episode, as in train()
    actor = make_actor(GCNPolicyNet(vectors))
    steps = 3 if policy_kind == "short" else env.budget  # "short": the rollout ends at max_steps, rows still playing
    outs = []
    for fast in (True, False):
        env.set_seed(3)
        torch.manual_seed(3)
        with torch.no_grad():
            policy = None if policy_kind == "random" else EpisodeParamsCache(actor)
            keys = static if policy is not None else EPISODE_STATIC_KEYS
            outs.append(rollout_episodes(env, steps, policy, static_keys=keys) if fast else
                        env.rollout(steps, policy, break_when_all_done=True, auto_reset=True))
    fast, plain = outs
    assert fast.shape == plain.shape and fast.shape[1] > 1 and fast.names == plain.names
    if policy_kind == "short":
        assert fast.shape[1] == steps and not plain[("next", "done")][:, -1].all()
    else:
        played = plain[("next", "done")].squeeze(-1).long().cumsum(1).eq(0).sum(1)
        assert played.min() < played.max()  # rows ended at different steps: the masks of done rows are repeated
    assert set(fast.keys(True, True)) == set(plain.keys(True, True))
    for key in plain.keys(True, True):
        assert torch.equal(fast.get(key), plain.get(key)), key
    assert fast.get(K.NODE_CLASS).stride(1) == 0  # stored once
    if policy_kind != "random":
        assert fast.get(K.LOGITS).stride(1) == 0


def test_rollout_episodes_refuses_a_static_key_that_changes(tiny_world):
    from keys_rl.envs.rollout import rollout_episodes

    env = SemanticMapEnv(batch_size=2, seed=0, world=tiny_world)
    with pytest.raises(RuntimeError, match="changed within an episode"):
        rollout_episodes(env, env.budget, static_keys=(K.ACTION_MASK,))


@pytest.mark.parametrize("change", ["extra", "missing"])
def test_rollout_episodes_refuses_steps_whose_entries_differ_from_the_first(tiny_world, change):
    from keys_rl.envs.rollout import rollout_episodes

    class Drifting(SemanticMapEnv):  # from the second step on, the observation gains or loses an entry
        def _step(self, tensordict):
            out = super()._step(tensordict)
            if int(self._state[K.GOAL_COUNT].max()) >= 2:
                out = out.exclude(K.GOAL_COUNT) if change == "missing" else out.set("debug", out.get(K.DONE).clone())
            return out

    env = Drifting(batch_size=4, seed=0, world=tiny_world, mask_visited=True)
    with pytest.raises(RuntimeError, match="missing at step 1" if change == "missing" else "'debug'.* not in the first"):
        rollout_episodes(env, env.budget)


@pytest.mark.parametrize("privileged", [False, True])
def test_partial_step_gives_the_playing_rows_a_full_step_and_freezes_the_others(tiny_world, privileged):
    """SemanticMapEnv steps only the rows in TorchRL's "_step" when at most half of a large batch plays."""
    from keys_rl.masks import uniform_choice

    B = 300  # partial steps start at 256 rows
    envs = [SemanticMapEnv(batch_size=B, seed=7, world=tiny_world, privileged=privileged, start_pose="random",
                           track_path=True) for _ in range(2)]
    tds = [e.reset() for e in envs]
    assert torch.equal(tds[0][K.ACTION_MASK], tds[1][K.ACTION_MASK])
    action = uniform_choice(tds[0][K.ACTION_MASK], torch.Generator().manual_seed(0))
    played = torch.zeros(B, dtype=torch.bool)
    played[torch.randperm(B, generator=torch.Generator().manual_seed(1))[:100]] = True
    before = envs[1]._state.clone()
    full = envs[0].step(tds[0].set(K.ACTION, action))["next"]
    part = envs[1].step(tds[1].set(K.ACTION, torch.where(played, action, 0)).set("_step", played))["next"]
    same = lambda a, b: torch.testing.assert_close(a, b, rtol=0, atol=0, equal_nan=True)  # noqa: E731  (NaN: not a pose)
    assert set(part.keys(True, True)) == set(full.keys(True, True))
    for key in full.keys(True, True):
        same(part.get(key)[played], full.get(key)[played])
    after = envs[1]._state
    assert set(after.keys()) == set(before.keys())
    for key in before.keys():
        same(after.get(key)[~played], before.get(key)[~played])  # frozen
        same(after.get(key)[played], envs[0]._state.get(key)[played])
    assert bool(part.get(K.REWARD)[~played].eq(0).all())


def test_run_episodes_sub_batch_gives_the_same_episodes(tiny_world, monkeypatch):
    """Only the rows still playing act and step: a deterministic policy plays the very same episodes."""
    from tensordict.nn import TensorDictModule

    from keys_rl.evaluate import run_episodes

    calls, real = [], SemanticMapEnv._partial_step
    monkeypatch.setattr(SemanticMapEnv, "_partial_step", lambda self, *a: calls.append(1) or real(self, *a))

    greedy = TensorDictModule(lambda m, p: torch.where(m, p, -1.0).argmax(-1),  # the first best pose: no ties drawn
                              in_keys=[K.ACTION_MASK, K.ORACLE_PROB], out_keys=[K.ACTION])
    res = []
    for sub in (True, False):
        env = SemanticMapEnv(batch_size=400, seed=3, world=tiny_world, start_pose="random", track_path=True,
                             privileged=[K.ORACLE_PROB])
        res.append(run_episodes(env, greedy, 800, progress=False, sub_batch=sub))
    assert res[0]["steps"].min() < res[0]["steps"].max()  # episodes end at different steps
    assert calls  # the partial steps ran
    for key in res[1]:
        assert torch.equal(res[0][key], res[1][key]), key


def finds_two_thirds(env, seed=0):
    """A policy that goes straight to the target in two rows of three (so most episodes end at once), else at random."""
    from keys_rl.masks import uniform_choice

    gen = torch.Generator().manual_seed(seed)

    def policy(td):
        mask = td[K.ACTION_MASK]
        found = env._state["found"] & mask
        use = found.any(-1) & (torch.arange(mask.shape[0]) % 3 != 0)
        return td.set(K.ACTION, torch.where(use, found.int().argmax(-1), uniform_choice(mask, gen)))

    return policy


def test_the_envs_accelerator_path_steps_every_row_and_gives_the_same_rollout(tiny_world, monkeypatch):
    """Off the CPU the env never counts the rows of a partial step (a host read): it steps every row, with the
    same observations; and an action outside the mask fails on the device (torch._assert_async)."""
    import keys_rl.masks
    from keys_rl.envs.rollout import rollout_episodes

    calls, real = [], SemanticMapEnv._partial_step
    monkeypatch.setattr(SemanticMapEnv, "_partial_step", lambda self, *a: calls.append(1) or real(self, *a))
    outs = {}
    for cheap in (True, False):
        monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", cheap)
        calls.clear()
        env = SemanticMapEnv(batch_size=300, seed=2, world=tiny_world)  # partial steps from 256 rows
        outs[cheap] = (rollout_episodes(env, env.budget, finds_two_thirds(env)), len(calls))
    (cpu, partial), (accelerator, none) = outs[True], outs[False]
    assert partial > 0 and none == 0
    assert set(cpu.keys(True, True)) == set(accelerator.keys(True, True))
    for key in cpu.keys(True, True):
        assert torch.equal(cpu.get(key), accelerator.get(key)), key
    env = SemanticMapEnv(batch_size=2, seed=2, world=tiny_world)
    td = env.reset()
    bad = (~td[K.ACTION_MASK]).int().argmax(-1)  # a landmark node in each row
    with pytest.raises(RuntimeError):
        env.step(td.set(K.ACTION, bad))
