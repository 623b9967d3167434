"""What a TorchRL user's own loops take from keys_rl: the env's action spec in TorchRL's value-based modules,
a finite-masked actor for discrete SAC, compact frames and their map bank, and the public evaluation of any actor."""

import json
import math

import pytest
import torch
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import RandomPolicy
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DiscreteSACLoss, DQNLoss

from conftest import run_evaluate_cli

from keys_rl import SemanticMapEnv
from keys_rl import keys as K
from keys_rl.algos import q_network, reachable_entropy
from keys_rl.store.checkpoint import save_checkpoint
from keys_rl.envs import MapBank
from keys_rl.errors import KeysRLError
from keys_rl.nn import FINITE_NEG_INF, build_actor, build_net, make_actor
from keys_rl.evaluate import evaluate_policy
from keys_rl.world import class_vectors

MODEL = {"gcn_channels": [16], "mlp_channels": [16, 8]}


@pytest.fixture
def env(tiny_world):
    return SemanticMapEnv(batch_size=4, world=tiny_world, seed=0)


def _q_actor(env, spec=None):
    torch.manual_seed(0)
    q = q_network(MODEL, class_vectors(list(env.ontology.classes)))
    # a batched env's spec for a module: its unbatched action spec (or env.full_action_spec), TorchRL's convention
    return QValueActor(q, spec=env.action_spec_unbatched if spec is None else spec, action_mask_key=K.ACTION_MASK)


def _allowed(td) -> bool:
    return bool(td[K.ACTION_MASK].gather(-1, td[K.ACTION][..., None]).all())


@pytest.mark.parametrize("spec", ["action_spec_unbatched", "full_action_spec"])
def test_qvalue_actor_takes_the_env_spec_and_acts_greedily_on_allowed_nodes(env, spec):
    qa = _q_actor(env, getattr(env, spec))
    td = qa(env.reset())
    masked = td["action_value"].masked_fill(~td[K.ACTION_MASK], float("-inf"))
    assert _allowed(td) and torch.equal(td[K.ACTION], masked.argmax(-1))
    assert qa(env.rollout(4, qa, break_when_any_done=False).reshape(-1))[K.ACTION].shape == (16,)  # replay batches


def test_dqn_loss_takes_the_env_spec_and_gives_a_finite_loss(env):
    qa = _q_actor(env)
    loss = DQNLoss(qa, action_space=env.action_spec, delay_value=True)
    loss.make_value_estimator(gamma=0.5)
    data = env.rollout(6, qa, break_when_any_done=False).reshape(-1)
    out = loss(data)
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and loss.action_space == "categorical"
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in qa.parameters())


def test_egreedy_on_the_env_spec_explores_allowed_nodes_from_the_env_generator(env):
    qa = _q_actor(env)
    explore = TensorDictSequential(qa, EGreedyModule(env.action_spec, eps_init=1.0, action_mask_key=K.ACTION_MASK))
    runs = []
    for _ in range(2):
        env.set_seed(5)
        td = env.rollout(8, explore, break_when_any_done=False)
        assert _allowed(td)
        runs.append(td[K.ACTION])
    assert torch.equal(*runs)  # eps 1: every action is the spec's draw, from the env's seeded generator


def test_random_policy_of_the_env_spec_draws_allowed_nodes(env):
    td = env.rollout(12, RandomPolicy(env.action_spec), break_when_any_done=False)
    assert _allowed(td)


def test_discrete_sac_with_a_finite_mask_gives_finite_losses_and_a_reachable_target(env):
    torch.manual_seed(0)
    vectors = class_vectors(list(env.ontology.classes))
    actor = make_actor(build_net(MODEL, vectors), neg_inf=FINITE_NEG_INF)
    q = q_network(MODEL, vectors)
    target = reachable_entropy(env)
    loss = DiscreteSACLoss(actor, q, action_space=env.action_spec, num_actions=env.action_spec.n,
                           target_entropy=target)
    loss.make_value_estimator(gamma=0.5)
    data = env.rollout(6, actor, break_when_any_done=False).reshape(-1)
    out = loss(data)
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy"):
        assert torch.isfinite(out[key]).all(), key
    # the uniform policy over the allowed nodes reaches it: log(#allowed) >= target on every frame
    assert (data[K.ACTION_MASK].sum(-1).float().log() >= target).all()
    assert target < 0.98 * math.log(env.action_spec.n)  # TorchRL's "auto" target is not reachable


def test_the_default_actor_keeps_minus_infinity(env):
    torch.manual_seed(0)
    actor = make_actor(build_net(MODEL, class_vectors(list(env.ontology.classes))))
    td = env.reset()
    dist = actor.get_dist(actor[0](td))
    assert torch.isneginf(dist.logits[~td[K.ACTION_MASK]]).all()


def test_a_compact_frame_without_the_bank_names_map_bank(tiny_world):
    env = SemanticMapEnv(batch_size=2, world=tiny_world, seed=0, compact=True)
    actor = build_actor(MODEL, None, env.ontology)
    with pytest.raises(KeysRLError, match=r"MapBank\(env.map_bank\)"):
        actor(env.reset())
    assert _allowed(TensorDictSequential(MapBank(env.map_bank), actor)(env.reset()))


def test_the_map_bank_travels_with_a_dumped_buffer(tiny_world, tmp_path):
    env = SemanticMapEnv(batch_size=2, env_id=[0, 1], world=tiny_world, seed=0, compact=True)
    rb = ReplayBuffer(storage=LazyTensorStorage(100))
    rb.extend(env.rollout(5, break_when_any_done=False).reshape(-1))
    rb.dumps(tmp_path)
    MapBank(env.map_bank).dump(tmp_path)
    loaded = ReplayBuffer(storage=LazyTensorStorage(100))
    loaded.loads(tmp_path)
    bank = MapBank.load(tmp_path)
    sample = bank(loaded[:])
    full = SemanticMapEnv(batch_size=2, env_id=[0, 1], world=tiny_world, seed=0)
    ref = full.rollout(5, break_when_any_done=False).reshape(-1)
    for key in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK):
        assert torch.equal(sample[key], ref[key]), key


def test_map_bank_gives_a_full_observation_of_its_env_its_own_maps(env, tiny_world):
    td = env.reset()
    bank = MapBank(SemanticMapEnv(batch_size=1, world=tiny_world, seed=3, compact=True).map_bank)  # env 0's map
    out = bank(td.clone())
    assert all(torch.equal(out[k], td[k]) for k in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK))
    assert torch.equal(bank(td.exclude(K.MAP_ID))[K.NODE_CLASS], td[K.NODE_CLASS])  # no id: nothing filled


def test_evaluate_policy_gives_the_cli_metrics_for_the_same_seed(tmp_path):
    torch.manual_seed(1)
    actor = build_actor(MODEL, None, SemanticMapEnv(batch_size=1).ontology)
    from keys_rl.world import Ontology

    path = save_checkpoint(tmp_path / "p.pt", actor, model_cfg=MODEL, vocab_cfg=None, ontology=Ontology.load("paper"))
    proc = run_evaluate_cli(f"policy={path}", "seed=7", "eval.env_set=unseen_env", tmp_path=tmp_path, episodes=40)
    assert proc.returncode == 0, proc.stderr
    cli = json.loads((tmp_path / "metrics.json").read_text())
    tiny = {"num_poses": 50, "landmarks_min": 5, "landmarks_max": 20}  # run_evaluate_cli's world
    mine = evaluate_policy(actor, env_set="unseen_env", episodes=40, seed=7, world=tiny)
    for key in ("success_rate", "steps_to_target", "path_length", "spl", "env_ids"):
        assert mine[key] == pytest.approx(cli[key], rel=1e-6), key
    assert mine["per_class"].keys() == cli["per_class"].keys()
    other = evaluate_policy(actor, env_set="unseen_env", episodes=40, seed=8, world=tiny)
    assert (other["success_rate"], other["path_length"]) != (mine["success_rate"], mine["path_length"])


def _batched(cls, world, **kw):
    from functools import partial

    from torchrl.envs import TransformedEnv

    from keys_rl.envs import PartialResetActionMask
    return TransformedEnv(cls(2, partial(SemanticMapEnv, batch_size=2, world=world, **kw)), PartialResetActionMask())


def _first_random_actions(env, seed, advance=0):
    env.set_seed(seed)
    td = env.reset()
    for _ in range(advance):
        env.rand_action(td)
    env.set_seed(seed)
    td = env.reset()
    return env.rand_action(td)[K.ACTION].clone()


@pytest.mark.parametrize("cls", ["SerialEnv", pytest.param("ParallelEnv", marks=pytest.mark.slow)])
def test_batched_workers_of_one_seed_are_warned_of_and_set_seed_makes_them_distinct(tiny_world, cls):
    import warnings

    import torchrl.envs

    from keys_rl.envs import IdenticalWorkersWarning
    env = _batched(getattr(torchrl.envs, cls), tiny_world)
    try:
        with pytest.warns(IdenticalWorkersWarning, match=r"seeds \[0, 0\]"):
            td = env.reset()
        assert torch.equal(td[K.TARGET][0], td[K.TARGET][1])  # what the warning is about
        env.set_seed(3)
        with warnings.catch_warnings():
            warnings.simplefilter("error", IdenticalWorkersWarning)
            env.reset()
        # the batched env's random actions follow set_seed: the same after other draws, other for another seed
        first = _first_random_actions(env, 5)
        assert torch.equal(_first_random_actions(env, 5, advance=3), first)
        assert not torch.equal(_first_random_actions(env, 6), first)
    finally:
        env.close()
