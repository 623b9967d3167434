"""Tests of keys_rl.masks: the masked sums, and the switch between the CPU and the accelerator paths
(``host_reads_are_cheap``): run on CPU tensors, the accelerator paths train the very same weights and read nothing
on the host during a training rollout's steps."""

import pytest
import torch
from test_train import tiny_cfg

import keys_rl.masks
import keys_rl.masks as M
from keys_rl import SemanticMapEnv
from keys_rl.envs import AgentStackEnv
from keys_rl.nn import EpisodeParamsCache, FastGCNPolicyNet, StackedPolicyNet, WaveUniforms, make_actor
from keys_rl.envs.rollout import _Steps, rollout_episodes
from keys_rl.train import train

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels


def test_masked_sums_in_blocks_and_outside_equal_the_plain_expressions(monkeypatch):
    g = torch.Generator().manual_seed(0)
    mask = torch.rand(7, 3, 11, generator=g) > 0.4
    values = torch.randn(7, 11, 2, generator=g, requires_grad=True)
    weight = torch.randn(7, 3, 2, generator=g)
    res = []
    for chunk in (M._CHUNK_BYTES, 3 * 11 * 4 * 2):  # one product; blocks of 2 rows (the last block: 1 row)
        monkeypatch.setattr(M, "_CHUNK_BYTES", chunk)
        values.grad = None
        out = M.masked_sums(mask, values)
        (out * weight).sum().backward()
        res.append((out.detach(), values.grad.clone()))
    values.grad = None
    plain = torch.bmm(mask.float(), values)
    (plain * weight).sum().backward()
    for out, grad in res:
        torch.testing.assert_close(out, plain.detach(), rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(grad, values.grad, rtol=1e-6, atol=1e-6)
    support = torch.rand(7, 1, 11, generator=g) > 0.5
    assert torch.equal(M.outside(mask, support), mask & ~support)


def test_masked_exp_and_its_gradients_are_the_plain_expressions_bit_for_bit():
    """The weights, the row max and (on the mask) the gradients of the plain masked softmax numerator; empty rows and
    a masked entry above every allowed one included, the whole batch through torch.vmap as well."""
    g = torch.Generator().manual_seed(1)
    logits = (torch.randn(6, 9, generator=g) * 4).requires_grad_()
    mask = torch.rand(6, 9, generator=g) > 0.5
    mask[0] = False  # an empty row: weights 0, top 0
    mask[1, :] = True
    mask[2, 3] = False
    with torch.no_grad():
        logits[2, 3] = 50.0  # masked, above every allowed entry
    weight = torch.randn(6, 9, generator=g)
    top = torch.where(mask, logits, float("-inf")).amax(-1, keepdim=True).detach()
    top = torch.where(torch.isfinite(top), top, 0.0)
    plain = (logits - top).clamp_max(0.0).exp() * mask
    (plain * weight).sum().backward()
    want = logits.grad.clone()
    logits.grad = None
    w, got_top = M.masked_exp(logits, mask)
    (w * weight).sum().backward()
    assert torch.equal(w, plain) and torch.equal(got_top, top)
    assert torch.equal(logits.grad[mask], want[mask]) and bool((logits.grad[~mask] == 0).all())
    with torch.no_grad():
        assert torch.equal(M.masked_exp(logits, mask)[0], plain)  # the plain path (no graph)
    vmapped = torch.vmap(lambda x, m: M.masked_exp(x, m)[0])(logits, mask)
    assert torch.equal(vmapped, plain)


@pytest.mark.parametrize("agents", [1, 2])
def test_training_on_the_accelerator_paths_gives_the_cpu_paths_weights_bit_for_bit(tmp_path, monkeypatch, agents):
    """What device=cuda runs differently (every sync-free branch), run on CPU: the very same trained weights."""
    fast = ["train.episodes=256", "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false", "log.logger=none",
            f"agents={agents}"]
    ckpts = []
    for cheap in (True, False):
        monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", cheap)
        m = train(tiny_cfg(tmp_path / f"cheap{cheap}", *fast))
        ckpts += [[torch.load(a["checkpoint"], weights_only=True)["state_dict"] for a in m.get("agents", [m])]]
    for cpu, accelerator in zip(*ckpts):
        assert cpu.keys() == accelerator.keys() and all(torch.equal(cpu[k], accelerator[k]) for k in cpu)


#: Tensor methods that read values on the host (a wait for the device on an accelerator); .numpy() is not one of
#: them: it refuses device tensors
_HOST_READS = ("__bool__", "__int__", "__float__", "__index__", "item", "tolist", "cpu", "nonzero", "unique")


def _reads_a_mask(index) -> bool:
    """Whether an index holds a bool tensor (indexing by a mask counts its True entries on the host)."""
    parts = index if isinstance(index, tuple) else (index,)
    return any(isinstance(p, torch.Tensor) and p.dtype == torch.bool for p in parts)


@pytest.fixture
def host_reads(monkeypatch):
    """Counts host reads of tensor values (the list's entries name them) while ``reads.on`` is True."""
    class Reads(list):
        on = False

    reads = Reads()

    def counting(name, real, when=lambda *a: True):
        def method(*args, **kwargs):
            if reads.on and when(*args):
                reads.append(name)
            return real(*args, **kwargs)
        return method

    for name in _HOST_READS:
        monkeypatch.setattr(torch.Tensor, name, counting(name, getattr(torch.Tensor, name)))
    for name in ("__getitem__", "__setitem__"):
        monkeypatch.setattr(torch.Tensor, name, counting(name, getattr(torch.Tensor, name),
                                                         lambda t, index, *v: _reads_a_mask(index)))
    for name in ("nonzero", "equal", "unique", "masked_select"):
        monkeypatch.setattr(torch, name, counting(f"torch.{name}", getattr(torch, name)))
    return reads


@pytest.mark.parametrize("agents", [1, 2])
def test_off_the_cpu_a_training_rollouts_steps_read_nothing_on_the_host(tiny_world, vectors, monkeypatch, host_reads,
                                                                        agents):
    """The collection loop of train(cfg) on the accelerator paths: apart from the reset (rejection sampling), the
    network's pass at the wave's first step and the final restacking (one read: the wave's length), no step reads
    a tensor's value on the host, so the device is never waited for. On the CPU paths the same loop reads (cheaply)."""
    def paused(real):
        def method(*args, **kwargs):
            was, host_reads.on = host_reads.on, False
            try:
                return real(*args, **kwargs)
            finally:
                host_reads.on = was
        return method

    for owner, name in ((SemanticMapEnv, "reset"), (FastGCNPolicyNet, "forward"), (_Steps, "rollout")):
        monkeypatch.setattr(owner, name, paused(getattr(owner, name)))
    counts = {}
    for cheap in (True, False):
        monkeypatch.setattr(keys_rl.masks, "CPU_HOST_READS", cheap)
        members = [SemanticMapEnv(batch_size=16, seed=k, world=tiny_world) for k in range(agents)]
        env = members[0] if agents == 1 else AgentStackEnv(members)
        torch.manual_seed(0)
        nets = [FastGCNPolicyNet(vectors) for _ in range(agents)]
        uniforms = WaveUniforms(env.budget, None if agents == 1 else [torch.Generator().manual_seed(k)
                                                                      for k in range(agents)], 16)
        net = nets[0] if agents == 1 else StackedPolicyNet(nets, 16)
        cache = EpisodeParamsCache(make_actor(net, uniform=uniforms), keep_graph=True, waves=True)
        uniforms.new_wave()
        host_reads.clear()
        host_reads.on = True
        with torch.no_grad():
            rollout = rollout_episodes(env, env.budget, cache)
        host_reads.on = False
        counts[cheap] = (list(host_reads), rollout.shape[1])
    (cpu_reads, steps), (device_reads, same_steps) = counts[True], counts[False]
    assert steps == same_steps and len(cpu_reads) >= steps  # the CPU paths: at least one read per step
    assert device_reads == []
