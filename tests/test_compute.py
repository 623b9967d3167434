"""The compute switch: ``reference``, ``fast`` and ``fastest`` compute the same things, to float32 rounding.

One harness for every pair of modes: the same seeded network, the same rollout, and each mode's own network form,
sampler-independent log-probabilities and loss (the builders of ``keys_rl.nn`` and ``keys_rl.train`` as the entry
points call them). Values are compared with float32-sized tolerances (another CPU's BLAS sums in another order);
only a seeded run against itself, on one machine, is compared bit for bit.
"""

import pytest
import torch
from test_train import TINY, compose_cfg, short_run_weights

from keys_rl import keys as K
from keys_rl.compute import MODES, Compute
from keys_rl.envs import make_env
from keys_rl.errors import ConfigError
from keys_rl.nn import EpisodeParamsCache, FastGCNPolicyNet, GCNPolicyNet, build_actor, policy_net
from keys_rl.train import train
from keys_rl.train.builders import build_loss
from keys_rl.world import Ontology

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels

ONTO = Ontology.load("paper")
PAIRS = [("reference", "fast"), ("fast", "fastest"), ("reference", "fastest")]


def test_each_mode_is_one_row_of_the_table_and_a_typo_is_refused():
    assert set(MODES) == {"reference", "fast", "fastest"}
    ref, fast, fastest = Compute("reference"), Compute("fast"), Compute("fastest")
    assert (ref.fast_net, ref.sampler, ref.reuse_logits, ref.lean_rollout) == (False, "torchrl", False, False)
    assert (fast.fast_net, fast.dedup_nodes, fast.normalisers) == (True, False, "masks")
    assert (fastest.dedup_nodes, fastest.normalisers) == (True, "visits")
    assert Compute.from_config(compose_cfg().compute) == Compute("fastest")  # the default
    assert Compute.from_config(compose_cfg("compute=reference", "compute.threads=1").compute) == Compute("reference", 1)
    with pytest.raises(ConfigError, match="compute"):
        Compute("fasterst")
    assert type(policy_net(build_actor({}, None, ONTO, ref))) is GCNPolicyNet
    assert type(policy_net(build_actor({}, None, ONTO, fast))) is FastGCNPolicyNet


def _rollout(seed: int = 0):
    """A seeded network (its weights do not depend on the mode) and one rollout of it, TorchRL's own."""
    cfg = compose_cfg(*TINY)
    env = make_env(cfg.env, "train", batch_size=24, seed=seed)
    torch.manual_seed(seed)
    actor = build_actor(cfg.model, cfg.vocab, env.ontology, Compute("reference"))
    with torch.no_grad():
        td = env.rollout(env.budget, actor, break_when_all_done=True)
    return cfg, env, actor.state_dict(), td


def _mode_outputs(mode: str, cfg, env, state: dict, td):
    """The first step's logits on the allowed nodes, the loss and its gradients, as ``mode`` computes them."""
    compute = Compute(mode)
    actor = build_actor(cfg.model, cfg.vocab, env.ontology, compute)
    actor.load_state_dict(state)
    first = td[:, 0]
    mask = first[K.ACTION_MASK]
    logits = (EpisodeParamsCache(actor) if compute.reuse_logits else actor)(first.clone())[K.LOGITS]
    loss = build_loss(cfg, actor, compute)(td)
    total = sum(v for k, v in loss.items() if k.startswith("loss_"))
    grads = torch.autograd.grad(total, [p for p in actor.parameters() if p.requires_grad])
    return logits[mask], total.detach(), grads


@pytest.mark.parametrize("a,b", PAIRS, ids=[f"{a}-{b}" for a, b in PAIRS])
def test_modes_give_the_same_logits_loss_and_gradients_up_to_float_rounding(a, b):
    cfg, env, state, td = _rollout()
    (la, va, ga), (lb, vb, gb) = _mode_outputs(a, cfg, env, state, td), _mode_outputs(b, cfg, env, state, td)
    torch.testing.assert_close(la, lb, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(va, vb, rtol=1e-4, atol=1e-5)
    for x, y in zip(ga, gb):
        torch.testing.assert_close(x, y, rtol=1e-3, atol=1e-5)
    assert any(float(g.abs().max()) > 1e-3 for g in ga)  # a real gradient, not two zeros


@pytest.mark.parametrize("mode", list(MODES))
def test_every_mode_trains_end_to_end_and_a_seed_gives_the_same_weights(tmp_path, mode):
    a, b = (short_run_weights(tmp_path / name, f"compute={mode}", *TINY) for name in "ab")
    assert all(torch.equal(a[k], b[k]) for k in a)  # on one machine: exact by construction
    assert not all(torch.equal(a[k], short_run_weights(tmp_path / "c", f"compute={mode}", "seed=1", *TINY)[k])
                   for k in a if "class_vectors" not in k)


def test_reference_mode_refuses_a_stack():
    with pytest.raises(ConfigError, match="agents"):
        train(compose_cfg(*TINY, "compute=reference", "agents=2", "train.episodes=64", "eval.env_sets=[]"))
