"""Baselines on hand-built maps, and the env's oracle scores against a hand computation."""

import pytest
import torch
from tensordict import TensorDict

import keys_rl.baselines.policies as baselines
from keys_rl import SemanticMapEnv, keys as K
from keys_rl.baselines import (BASELINES, OracleBlindPolicy, OraclePaperPolicy, OraclePolicy, OraclePriorPolicy,
                               OracleStaticPolicy, RandomPolicy, make_baseline)
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.evaluate.episodes import run_episodes
from keys_rl.world import WorldConfig, environment

# A hand-built map: 5 poses, 3 landmarks with known P(target | landmark) and visibility.
#   landmark A (P=0.5) seen from poses 0, 1;  B (P=0.6) from 1, 2;  C (P=0.3) from 3;  pose 4 sees nothing.
HAND_P = {"A": 0.5, "B": 0.6, "C": 0.3}
HAND_SEEN = {"A": (0, 1), "B": (1, 2), "C": (3,)}
NUM_POSES = 5


def hand_scores(checked=()):
    """(oracle_prob, oracle_paper) per pose, by the definitions, with ``checked`` landmarks known empty."""
    prob, paper = [], []
    for pose in range(NUM_POSES):
        lms = [lm for lm, poses in HAND_SEEN.items() if pose in poses]
        miss = 1.0
        for lm in lms:
            if lm not in checked:
                miss *= 1.0 - HAND_P[lm]
        prob.append(1.0 - miss)
        paper.append(max((HAND_P[lm] for lm in lms), default=0.0))
    return prob, paper


def hand_td(rows=1, visited=(), checked=()):
    """Observation of the hand-built map: 5 pose slots + 3 landmark slots (never allowed)."""
    prob, paper = hand_scores(checked)
    mask = torch.zeros(rows, NUM_POSES + 3, dtype=torch.bool)
    mask[:, :NUM_POSES] = True
    mask[:, list(visited)] = False
    pad = [0.0] * 3
    return TensorDict(
        {
            K.ACTION_MASK: mask,
            K.ORACLE_PROB: torch.tensor([prob + pad] * rows),
            K.ORACLE_PAPER: torch.tensor([paper + pad] * rows),
        },
        batch_size=[rows],
    )


def test_hand_scores_are_the_definition():
    prob, paper = hand_scores()
    assert prob == pytest.approx([0.5, 1 - 0.5 * 0.4, 0.6, 0.3, 0.0])
    assert paper == pytest.approx([0.5, 0.6, 0.6, 0.3, 0.0])


def test_oracle_picks_best_pose_then_updates_after_failed_visit():
    assert OraclePolicy(seed=0)(hand_td())[K.ACTION].item() == 1  # 0.8: sees both A and B
    # pose 1 visited in vain: A and B are known empty, so poses 0 and 2 drop to 0 and pose 3 is best
    prob, _ = hand_scores(checked=("A", "B"))
    assert prob[0] == 0.0 and prob[2] == 0.0 and prob[3] == pytest.approx(0.3)
    td = hand_td(visited=(1,), checked=("A", "B"))
    assert OraclePolicy(seed=0)(td)[K.ACTION].item() == 3


def test_oracle_paper_picks_largest_single_landmark_with_uniform_ties():
    # poses 1 and 2 both see B (0.6, the largest single P): a tie, broken uniformly at random
    action = OraclePaperPolicy(seed=0)(hand_td(rows=4000))[K.ACTION]
    assert set(action.tolist()) == {1, 2}
    assert abs((action == 1).float().mean().item() - 0.5) < 0.04
    # it does not update after a failed visit: with pose 1 visited it goes to pose 2 (B again)
    td = hand_td(rows=50, visited=(1,), checked=("A", "B"))
    assert (OraclePaperPolicy(seed=0)(td)[K.ACTION] == 2).all()


def test_oracle_ignores_masked_best_score():
    td = hand_td(visited=(1, 2))  # the two best poses are masked out
    assert OraclePolicy()(td)[K.ACTION].item() == 0


def test_random_is_uniform_over_allowed_entries():
    td = hand_td(rows=8000, visited=(0,))
    action = RandomPolicy(seed=3)(td)[K.ACTION]
    counts = torch.bincount(action, minlength=8)
    assert counts[0] == 0 and counts[NUM_POSES:].sum() == 0  # never masked, never a landmark
    assert ((counts[1:NUM_POSES].float() / 8000 - 0.25).abs() < 0.02).all()


def test_policies_are_seeded_and_leave_global_rng_alone():
    td = hand_td(rows=64)
    state = torch.get_rng_state()
    a = RandomPolicy(seed=5)(td.clone())[K.ACTION]
    assert torch.equal(torch.get_rng_state(), state)
    assert torch.equal(a, RandomPolicy(seed=5)(td.clone())[K.ACTION])
    assert not torch.equal(a, RandomPolicy(seed=6)(td.clone())[K.ACTION])
    p = RandomPolicy(seed=5)
    first = p(td.clone())[K.ACTION]
    p.set_seed(5)
    assert torch.equal(first, p(td.clone())[K.ACTION])


def test_make_baseline_names_and_errors():
    assert BASELINES[:6] == ("random", "oracle", "oracle_paper", "oracle_static", "oracle_prior", "oracle_blind")
    assert "oracle_travel" in BASELINES
    assert [type(make_baseline(n)) for n in BASELINES[:6]] == [RandomPolicy, OraclePolicy, OraclePaperPolicy,
                                                               OracleStaticPolicy, OraclePriorPolicy, OracleBlindPolicy]
    with pytest.raises(ConfigError) as err:
        make_baseline("orcale")
    msg = str(err.value)
    assert "policy='orcale'" in msg and "oracle_paper" in msg and "did you mean policy=oracle?" in msg


def test_oracle_without_privileged_keys_says_how_to_fix():
    td = TensorDict({K.ACTION_MASK: torch.ones(1, 3, dtype=torch.bool)}, [1])
    with pytest.raises(KeyError, match="privileged=True"):
        OraclePolicy()(td)


# ---------------------------------------------------------------------------- the env
def _neighbours(td, row, num_poses):
    """{pose: [landmark slots seen from it]} from the observation's edge list."""
    ei, em = td[K.EDGE_INDEX][row], td[K.EDGE_MASK][row]
    seen = {}
    for (a, b), ok in zip(ei.T.tolist(), em.tolist()):
        if not ok:
            continue
        lm, pose = (a, b) if a >= num_poses else (b, a)
        if lm >= num_poses and pose < num_poses:
            seen.setdefault(pose, []).append(lm)
    return seen


def _by_hand(td, row, P, num_poses, checked):
    target = int(td[K.TARGET][row])
    cls = td[K.NODE_CLASS][row]
    seen = _neighbours(td, row, num_poses)
    prob, paper = torch.zeros(num_poses), torch.zeros(num_poses)
    for pose, lms in seen.items():
        ps = [float(P[target, cls[lm]]) for lm in lms]
        miss = 1.0
        for lm, p in zip(lms, ps):
            if lm not in checked:
                miss *= 1.0 - p
        prob[pose], paper[pose] = 1.0 - miss, max(ps)
    return prob, paper, seen


def test_env_oracle_scores_match_hand_computation(tiny_world):
    """oracle_prob = 1 - prod(1 - P) over the landmarks a pose sees; after a failed visit the
    landmarks seen from the visited pose are known empty and the poses sharing them drop."""
    env_id, n_pose, B = 4, tiny_world["num_poses"], 8
    env = SemanticMapEnv(batch_size=B, env_id=env_id, privileged=True, world=tiny_world, seed=2)
    P = environment(env_id, WorldConfig(**tiny_world), env.ontology)[1][0]
    td = env.reset()
    walker, oracle = RandomPolicy(seed=0), OraclePolicy(seed=0)
    checked = [set() for _ in range(B)]
    dropped = 0
    alive = torch.ones(B, dtype=torch.bool)
    for _ in range(4):
        for row in alive.nonzero().squeeze(-1).tolist():
            prob, paper, _ = _by_hand(td, row, P, n_pose, checked[row])
            torch.testing.assert_close(td[K.ORACLE_PROB][row, :n_pose], prob, atol=1e-5, rtol=0)
            torch.testing.assert_close(td[K.ORACLE_PAPER][row, :n_pose], paper, atol=1e-6, rtol=0)
            assert (td[K.ORACLE_PROB][row, n_pose:] == 0).all()
        # the oracle would choose a best allowed pose
        best = torch.where(td[K.ACTION_MASK], td[K.ORACLE_PROB], -1.0).amax(-1)
        pick = oracle(td.clone())[K.ACTION]
        assert torch.equal(td[K.ORACLE_PROB].gather(1, pick[:, None]).squeeze(1), best)
        td = walker(td)
        for row in alive.nonzero().squeeze(-1).tolist():  # prefer a pose sharing a likely landmark
            seen = _neighbours(td, row, n_pose)
            open_ = [p for p in seen if td[K.ACTION_MASK][row, p] and td[K.ORACLE_PROB][row, p] > 0]
            shared = [p for p in open_ if any(q != p and set(seen[p]) & set(o) for q, o in seen.items())]
            if shared:
                td[K.ACTION][row] = min(shared, key=lambda p: float(td[K.ORACLE_PROB][row, p]))
        td = env.step(td)
        action, nxt = td[K.ACTION], td["next"]
        alive &= ~nxt[K.DONE].squeeze(-1)
        for row in alive.nonzero().squeeze(-1).tolist():
            seen = _neighbours(td, row, n_pose)
            mine = set(seen.get(int(action[row]), []))
            for pose, lms in seen.items():
                old, new = td[K.ORACLE_PROB][row, pose], nxt[K.ORACLE_PROB][row, pose]
                if pose != int(action[row]) and mine & set(lms) and old > 0:  # shares a landmark
                    assert new < old - 1e-6
                    dropped += 1
                elif not mine & set(lms):
                    assert new == pytest.approx(float(old), abs=1e-6)
            checked[row] |= mine
        td = nxt
    assert dropped > 0  # the drop was actually exercised


def test_random_never_repeats_and_never_picks_landmarks(tiny_world):
    n_pose = tiny_world["num_poses"]
    env = SemanticMapEnv(batch_size=32, env_id=1, world=tiny_world, seed=0)
    policy = RandomPolicy(seed=1)
    td = env.reset()
    chosen = [[] for _ in range(32)]
    alive = torch.ones(32, dtype=torch.bool)
    for _ in range(env.budget):
        td = env.step(policy(td))
        for row in alive.nonzero().squeeze(-1).tolist():
            chosen[row].append(int(td[K.ACTION][row]))
        alive &= ~td["next", K.DONE].squeeze(-1)
        td = td["next"]
    assert all(a < n_pose for c in chosen for a in c)
    assert all(len(set(c)) == len(c) for c in chosen)
    assert max(len(c) for c in chosen) == env.budget


def _hand_env(batch_size, seed=0, privileged=True):
    """The hand-built map in the env: one target class ('keys') so P is two known numbers."""
    from keys_rl.world import Ontology

    onto = Ontology.from_dict({"name": "hand", "rooms": {"room": ["table", "shelf", "lamp"]},
                               "targets": {"keys": ["table", "shelf"]}})
    table, shelf, lamp = (onto.class_id(c) for c in ("table", "shelf", "lamp"))
    # nodes 0..4 poses (a chain), 5 = table (seen from 0, 1), 6 = shelf (1, 2), 7 = table (3), 8 = lamp (4)
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (5, 0), (5, 1), (6, 1), (6, 2), (7, 3), (8, 4)]
    layout = TensorDict(
        {
            K.NODE_CLASS: torch.tensor([[0] * 5 + [table, shelf, table, lamp]]),
            K.NODE_MASK: torch.ones(1, 9, dtype=torch.bool),
            K.POSE_MASK: torch.tensor([[True] * 5 + [False] * 4]),
            K.EDGE_INDEX: torch.tensor(edges).T[None],
            K.EDGE_MASK: torch.ones(1, len(edges), dtype=torch.bool),
        },
        batch_size=[1],
    )
    env = SemanticMapEnv(batch_size=batch_size, env_id=3, privileged=privileged, ontology=onto, layouts=layout,
                         seed=seed)
    P = environment(3, WorldConfig(), onto)[1][0]
    keys = onto.class_id("keys")
    return env, float(P[keys, table]), float(P[keys, shelf])


def test_hand_built_map_in_env():
    env, pt, ps = _hand_env(400)
    assert 0.1 <= pt <= 0.9 and 0.1 <= ps <= 0.9
    td = env.reset()
    expect_prob = torch.tensor([pt, 1 - (1 - pt) * (1 - ps), ps, pt, 0.0, 0, 0, 0, 0])
    expect_paper = torch.tensor([pt, max(pt, ps), ps, pt, 0.0, 0, 0, 0, 0])
    torch.testing.assert_close(td[K.ORACLE_PROB], expect_prob.expand(400, -1), atol=1e-6, rtol=0)
    torch.testing.assert_close(td[K.ORACLE_PAPER], expect_paper.expand(400, -1), atol=1e-6, rtol=0)
    oracle = OraclePolicy(seed=0)
    td = env.step(oracle(td))
    assert (td[K.ACTION] == 1).all()  # sees both landmarks that can hold the keys
    nxt = td["next"]
    failed = ~nxt[K.DONE].squeeze(-1)
    assert 0 < failed.sum() < 400
    # a failed visit of pose 1 empties table 5 and shelf 6: poses 0 and 2 drop to 0, pose 3 keeps P(table)
    after = torch.tensor([0.0, 0, 0, pt, 0]).expand(int(failed.sum()), -1)
    torch.testing.assert_close(nxt[K.ORACLE_PROB][failed, :5], after, atol=1e-6, rtol=0)
    td = env.step(oracle(nxt))
    assert (td[K.ACTION][failed] == 3).all()
    assert td["next", K.TERMINATED][failed].all()  # the keys exist, so they must be at table 7


def test_oracle_paper_and_random_on_hand_built_map():
    env, pt, ps = _hand_env(300)
    td = env.reset()
    first = OraclePaperPolicy(seed=0)(td.clone())[K.ACTION]
    best = {1, 2} if ps > pt else {0, 1, 3}  # the poses that see the most likely single landmark
    assert set(first.tolist()) == best
    policy, chosen = RandomPolicy(seed=0), []
    alive = torch.ones(300, dtype=torch.bool)
    for _ in range(env.budget):
        td = env.step(policy(td))
        chosen.append(torch.where(alive, td[K.ACTION], -1))
        alive &= ~td["next", K.DONE].squeeze(-1)
        td = td["next"]
    chosen = torch.stack(chosen, 1)
    assert chosen.max() < 5  # never a landmark
    for row in chosen.tolist():
        picks = [a for a in row if a >= 0]
        assert len(picks) == len(set(picks)) <= 5  # never twice; the episode ends when poses run out
    assert not alive.any()


# ------------------------------------------------------- oracle_static, oracle_prior, oracle_blind
def test_oracle_static_equals_oracle_at_step_one_then_keeps_its_scores():
    env, pt, ps = _hand_env(400, privileged=[K.ORACLE_PROB, K.ORACLE_STATIC])
    td = env.reset()
    torch.testing.assert_close(td[K.ORACLE_STATIC], td[K.ORACLE_PROB], atol=0, rtol=0)
    static, oracle = OracleStaticPolicy(seed=0), OraclePolicy(seed=0)
    assert torch.equal(static(td.clone())[K.ACTION], oracle(td.clone())[K.ACTION])  # both: pose 1
    nxt = env.step(oracle(td))["next"]
    failed = ~nxt[K.DONE].squeeze(-1)
    torch.testing.assert_close(nxt[K.ORACLE_STATIC], td[K.ORACLE_STATIC], atol=0, rtol=0)  # never updated
    assert (oracle(nxt.clone())[K.ACTION][failed] == 3).all()  # the only landmark not yet ruled out
    # the static oracle still believes in the landmarks pose 1 ruled out: poses 0 or 2 (or 3 on a tie with 0)
    second = static(nxt.clone())[K.ACTION][failed]
    assert (second != 3).any() and set(second.tolist()) <= {0, 2, 3}


def test_oracle_static_is_no_better_than_oracle_on_the_same_episodes(tiny_world):
    world = {**tiny_world, "num_poses": 120, "landmarks_min": 40, "landmarks_max": 60}  # (searches of a few steps)

    def play(name):
        env = SemanticMapEnv(batch_size=200, env_id=2, world=world, seed=7, privileged=[K.ORACLE_PROB,
                                                                                          K.ORACLE_STATIC])
        r = run_episodes(env, make_baseline(name, seed=7), 600, progress=False)
        return r["steps"].double().mean().item(), r["success"].double().mean().item()

    (steps_o, succ_o), (steps_s, succ_s) = play("oracle"), play("oracle_static")
    assert steps_s > steps_o + 0.05 and succ_s <= succ_o + 0.01


def _prior_td(visited=()):
    """An observation of the two-class hand map below for the 'keys' target, ``visited`` poses masked."""
    from keys_rl.world import Ontology

    onto = Ontology.from_dict({"name": "hand2", "rooms": {"room": ["table", "shelf", "lamp"]},
                               "targets": {"keys": ["table", "shelf"]}})
    table, shelf, lamp = (onto.class_id(c) for c in ("table", "shelf", "lamp"))
    # poses 0..4; 5 = table (seen from 0, 1), 6 = shelf (1, 2), 7 = table (3), 8 = shelf (3, 4), 9 = lamp (4),
    # 10 = table that no pose sees (never holds an object)
    edges = [(0, 1), (1, 2), (2, 3), (3, 4), (5, 0), (5, 1), (6, 1), (6, 2), (7, 3), (8, 3), (8, 4), (9, 4)]
    mask = torch.tensor([[True] * 5 + [False] * 6])
    mask[0, list(visited)] = False
    td = TensorDict({
        K.NODE_CLASS: torch.tensor([[0] * 5 + [table, shelf, table, shelf, lamp, table]]),
        K.NODE_MASK: torch.ones(1, 11, dtype=torch.bool), K.POSE_MASK: torch.tensor([[True] * 5 + [False] * 6]),
        K.EDGE_INDEX: torch.tensor(edges).T[None], K.EDGE_MASK: torch.ones(1, len(edges), dtype=torch.bool),
        K.TARGET: torch.tensor([onto.class_id("keys")]), K.ACTION_MASK: mask,
        K.GOAL_COUNT: torch.tensor([[len(visited)]]),
    }, batch_size=[1])
    return td, onto


def _prior_monte_carlo(checked, samples=400_000, low=0.1, high=0.9):
    """P(pose sees keys | landmarks ``checked`` empty, at least one keys), theta ~ U(low, high) per class."""
    g = torch.Generator().manual_seed(0)
    theta = low + (high - low) * torch.rand(samples, 2, generator=g, dtype=torch.float64)  # table, shelf
    p = theta[:, [0, 1, 0, 1]]  # landmarks 5, 6, 7, 8
    obj = torch.rand(samples, 4, generator=g, dtype=torch.float64) < p
    keep = obj.any(1)
    for lm in checked:
        keep &= ~obj[:, lm - 5]
    o5, o6, o7, o8 = obj.unbind(1)
    sees = torch.stack([o5, o5 | o6, o6, o7 | o8, o8], 1)
    return sees[keep].double().mean(0)


@pytest.mark.parametrize("visited, checked", [((), ()), ((0,), (5,)), ((2,), (6,)), ((0, 4), (5, 8))])
def test_oracle_prior_posterior_matches_monte_carlo(visited, checked):
    td, onto = _prior_td(visited)
    score = OraclePriorPolicy(onto).scores(td)[0]
    mc = _prior_monte_carlo(checked)
    torch.testing.assert_close(score[:5].double(), mc, atol=4e-3, rtol=0)
    assert (score[5:] == 0).all()
    # a failed table lowers the belief in every table: pose 3 (table 7 + shelf 8) drops against pose 2 (shelf 6),
    # where the exact oracle, which knows P, keeps their ratio
    if visited == (0,):
        before = OraclePriorPolicy(onto).scores(_prior_td()[0])[0]
        assert score[3] / score[2] < before[3] / before[2] - 0.01


def test_oracle_prior_with_a_point_prior_ranks_as_the_exact_oracle(tiny_world):
    """With spawn_low == spawn_high the prior is P itself: the prior searcher's scores are the exact
    oracle's, up to the normalisation by P(at least one instance | checked landmarks empty)."""
    world = {**tiny_world, "spawn_low": 0.4, "spawn_high": 0.4}
    env = SemanticMapEnv(batch_size=16, env_id=1, world=world, seed=0, privileged=[K.ORACLE_PROB])
    prior, walker = OraclePriorPolicy(env.ontology, world), RandomPolicy(seed=0)
    td = env.reset()
    for _ in range(4):
        score, exact = prior.scores(td), td[K.ORACLE_PROB]
        scale = score.amax(-1, keepdim=True) / exact.amax(-1, keepdim=True)
        torch.testing.assert_close(score, exact * scale, atol=1e-5, rtol=1e-4)
        td = env.step(walker(td))["next"]


def test_oracle_prior_never_beats_oracle_in_expectation(tiny_world):
    def play(name):
        env = SemanticMapEnv(batch_size=200, env_id=[3, 4], world=tiny_world, seed=11, privileged=[K.ORACLE_PROB])
        policy = make_baseline(name, seed=11, ontology=env.ontology, world=tiny_world)
        r = run_episodes(env, policy, 800, progress=False)
        return r["steps"].double().mean().item(), r["success"].double().mean().item()

    (steps_o, succ_o), (steps_p, succ_p), (steps_r, _) = play("oracle"), play("oracle_prior"), play("random")
    assert steps_o <= steps_p + 0.02 and succ_p <= succ_o + 0.01  # the exact oracle knows more
    assert steps_p < steps_r - 0.5  # and the prior searcher is far better than chance


def test_oracle_prior_packs_each_batch_of_maps_once_and_never_reads_stale_edges(tiny_world, monkeypatch):
    """The packed visibility edges are built once per reset (the env hands out the same map tensors at every
    step), and anew for other maps: new layouts, or the same tensors changed in place."""
    packed = []
    real = baselines.landmark_edges
    monkeypatch.setattr(baselines, "landmark_edges", lambda td: packed.append(td.batch_size) or real(td))
    env = SemanticMapEnv(batch_size=4, world=tiny_world, fresh_layouts=True, seed=0)
    policy = OraclePriorPolicy(env.ontology, tiny_world)
    td = env.reset()
    for _ in range(3):
        td = env.step(policy(td))["next"]
    assert len(packed) == 1  # one batch of maps: packed at its first step only
    for td in (env.reset(), td.clone()):  # new maps; the same maps in new tensors
        assert torch.equal(policy.scores(td), OraclePriorPolicy(env.ontology, tiny_world).scores(td))
    td[K.EDGE_MASK][:, :] = False  # in place: no pose sees any landmark now, so every pose scores 0
    assert not policy.scores(td).any()


def test_oracle_prior_refuses_an_env_that_offers_visited_poses():
    td, onto = _prior_td(visited=())
    td[K.GOAL_COUNT] = torch.tensor([[2]])  # two goals chosen, yet every pose offered: mask_visited=false
    with pytest.raises(KeysRLError, match="mask_visited"):
        OraclePriorPolicy(onto)(td)


def _blind_env(batch_size):
    """The hand-built map of ``_hand_env`` with two targets that like different furniture."""
    from keys_rl.world import Ontology

    onto = Ontology.from_dict({"name": "hand3", "rooms": {"room": ["table", "shelf", "lamp"]},
                               "targets": {"keys": ["table", "shelf"], "wallet": ["shelf", "lamp"]}})
    env, _, _ = _hand_env(1)
    layout = env._layouts.select(*(K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK))[:1].clone()
    table, shelf, lamp = (onto.class_id(c) for c in ("table", "shelf", "lamp"))
    layout[K.NODE_CLASS] = torch.tensor([[0] * 5 + [table, shelf, table, lamp]])
    return SemanticMapEnv(batch_size=batch_size, env_id=5, privileged=[K.ORACLE_PROB, K.ORACLE_BLIND],
                          ontology=onto, layouts=layout, seed=1)


def test_oracle_blind_is_the_target_marginal_and_ignores_the_target():
    env = _blind_env(40_000)
    td = env.reset()
    assert len(set(td[K.TARGET].tolist())) == 2
    blind = td[K.ORACLE_BLIND]
    assert torch.equal(blind, blind[:1].expand_as(blind))  # the same for every row, whatever its target
    # Monte-Carlo over the env's own draws: the fraction of episodes whose target pose i sees
    found = env._state["found"].double().mean(0)
    torch.testing.assert_close(blind[0, :5].double(), found[:5], atol=0.01, rtol=0)
    # after a failed visit of pose 1 (for every row): the posterior among the rows still searching
    td[K.ACTION] = torch.full((40_000,), 1)
    nxt = env.step(td)["next"]
    alive = ~nxt[K.DONE].squeeze(-1)
    found = env._state["found"][alive].double().mean(0)
    torch.testing.assert_close(nxt[K.ORACLE_BLIND][alive][0, :5].double(), found[:5], atol=0.015, rtol=0)
    # permuting the targets of the rows changes no action
    policy = OracleBlindPolicy(seed=3)
    a = policy(nxt.clone())[K.ACTION]
    shuffled = nxt.clone()
    shuffled[K.TARGET] = shuffled[K.TARGET][torch.randperm(40_000, generator=torch.Generator().manual_seed(0))]
    policy.set_seed(3)
    assert torch.equal(policy(shuffled)[K.ACTION], a)
    assert K.TARGET not in policy.in_keys
