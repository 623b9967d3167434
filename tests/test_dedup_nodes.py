"""dedup_nodes (compute=fastest): the MLP runs once per distinct node embedding of a row. The grouping is exact (bit
for bit, integer hashing), the logits and gradients are the plain fast net's up to float rounding, the MLP really sees
fewer rows on a paper map, and checkpoints do not record it (tests/test_compute.py compares whole modes)."""

import pytest
import torch
from test_train import compose_cfg

from keys_rl import keys as K
from keys_rl.store.checkpoint import load_checkpoint, load_weights, save_checkpoint
from keys_rl.envs.make import make_env
from keys_rl.compute import Compute
from keys_rl.nn import build_actor, build_net, policy_net
from keys_rl.nn.shared_maps import distinct_rows, distinct_slots
from keys_rl.world import Ontology

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels

ONTO = Ontology.load("paper")
MAP = (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK)


def test_distinct_rows_groups_exactly_the_rows_that_are_equal_bit_for_bit():
    g = torch.Generator().manual_seed(0)
    base = torch.rand(7, 5, generator=g)
    base[3] = base[1]
    base[4, 2] = torch.nextafter(base[1, 2], torch.tensor(2.0))  # row 4 one ulp from row 1 in one entry
    base[4, [0, 1, 3, 4]] = base[1, [0, 1, 3, 4]]
    pick = torch.randint(0, 7, (40,), generator=g)
    t = base[pick]
    first, inverse = distinct_rows(t)
    assert torch.equal(t[first][inverse], t)
    assert first.numel() == torch.unique(t, dim=0).shape[0] == 6  # one group per distinct row of the 7
    assert torch.equal(first, first.sort().values) and int(first[0]) == 0  # groups in the order of their first row
    assert (pick == 1).any() and (pick == 4).any() and inverse[pick == 4][0] != inverse[pick == 1][0]  # one ulp apart
    f64, inv64 = distinct_rows(t.double())
    assert torch.equal(f64, first) and torch.equal(inv64, inverse)


def test_distinct_slots_packs_each_rows_distinct_entries():
    g = torch.Generator().manual_seed(1)
    index = torch.randint(0, 9, (6, 20), generator=g)
    slots, back = distinct_slots(index, shared=False)
    assert torch.equal(slots.gather(1, back), index)
    for row, s in zip(index, slots):
        n = torch.unique(row).numel()
        assert torch.equal(s[:n], torch.unique(row)) and bool((s[n:] == 0).all())
    assert slots.shape[1] == max(torch.unique(r).numel() for r in index)
    same = index[:1].expand(4, -1)
    slots, back = distinct_slots(same, shared=True)
    assert slots.shape[0] == 1 and torch.equal(slots.gather(1, back).expand(4, -1), same)


def _paper_batch(env_set: str, rows: int):
    cfg = compose_cfg()
    td = make_env(cfg.env, env_set, batch_size=rows, seed=3).reset()
    mask = td[K.ACTION_MASK].clone()
    mask[1::2, :400] = False  # rows of one (map, target) with other masks
    return cfg, td, mask


@pytest.mark.parametrize("env_set", ["train", "unseen_env"])
def test_on_a_paper_map_the_mlp_sees_far_fewer_rows_for_the_same_logits(env_set):
    cfg, td, mask = _paper_batch(env_set, 32)
    torch.manual_seed(0)
    net = policy_net(build_actor(cfg.model, cfg.vocab, ONTO))
    seen, out, grads = {}, {}, {}
    hook = net.mlp[1].register_forward_hook(lambda m, i, o: seen.__setitem__(net.dedup_nodes, i[0].shape[0]))
    weight = torch.randn(mask.shape, generator=torch.Generator().manual_seed(2))
    for dedup in (False, True):
        net.dedup_nodes = dedup
        out[dedup] = net(*[td[k] for k in MAP], td[K.TARGET], mask)
        grads[dedup] = torch.autograd.grad((out[dedup] * weight)[mask].sum(), list(net.parameters()))
    hook.remove()
    torch.testing.assert_close(out[True][mask], out[False][mask], atol=1e-6, rtol=1e-6)
    assert bool((out[True][~mask] == 0).all())
    for a, b in zip(grads[True], grads[False]):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)
    # about half of a paper map's poses see no landmark, and many others see the same ones the same way
    assert seen[True] < 0.4 * seen[False], seen


def test_the_compute_mode_chooses_it_and_it_is_not_part_of_a_checkpoint(tmp_path):
    vectors = torch.randn(len(ONTO.classes), 8).index_fill(0, torch.tensor([0]), 0.0)
    assert build_net({}, vectors, Compute("fastest")).dedup_nodes and not build_net({}, vectors, Compute("fast")).dedup_nodes
    deep = build_net({"gcn_channels": [16, 8]}, vectors, Compute("fastest"))  # two layers: the option does not apply
    assert deep.dedup_nodes and len(deep.convs) == 2
    actor = build_actor({}, None, ONTO, Compute("fastest"))
    path = save_checkpoint(tmp_path / "p.pt", actor, model_cfg={}, vocab_cfg=None, ontology=ONTO)
    assert "dedup_nodes" not in load_checkpoint(path)["model"]
    load_weights(build_actor({}, None, ONTO, Compute("fast")), path, model_cfg={})  # how it computes: no architecture


def test_the_training_loss_has_the_plain_gradients():
    from keys_rl.envs.rollout import rollout_episodes
    from keys_rl.train.builders import build_loss

    cfg = compose_cfg()
    env = make_env(cfg.env, "train", batch_size=16, seed=5)
    torch.manual_seed(0)
    actor = build_actor(cfg.model, cfg.vocab, ONTO)
    net = policy_net(actor)
    with torch.no_grad():
        td = rollout_episodes(env, env.budget, actor)
    grads = []
    for dedup in (False, True):  # the real loss on the real rollout (one network pass per episode)
        net.dedup_nodes = dedup
        out = build_loss(cfg, actor, Compute("fast"))(td)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))  # the default's: the objective only
        grads.append((total.detach(), torch.autograd.grad(total, list(net.parameters()))))
    torch.testing.assert_close(grads[0][0], grads[1][0], atol=1e-6, rtol=1e-6)
    for a, b in zip(grads[0][1], grads[1][1]):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


def test_a_target_blind_net_runs_its_mlp_once_per_map_whatever_the_targets():
    cfg, td, mask = _paper_batch("train", 32)
    cfg.model.target_blind = True
    net = policy_net(build_actor(cfg.model, cfg.vocab, ONTO))
    rows = []
    hook = net.mlp[1].register_forward_hook(lambda m, i, o: rows.append(i[0].shape[0]))
    targets = td[K.TARGET]
    assert torch.unique(targets).numel() > 1
    out = {}
    for dedup in (False, True):
        net.dedup_nodes = dedup
        for name, t in (("targets", targets), ("one target", torch.full_like(targets, int(targets[0])))):
            rows.clear()
            out[dedup, name] = (net(*[td[k] for k in MAP], t, mask), sum(rows))
    hook.remove()
    assert out[True, "targets"][1] == out[True, "one target"][1]  # one (map, target) pair: the target changes nothing
    assert out[False, "targets"][1] > out[False, "one target"][1]  # without the option: one pair per target
    torch.testing.assert_close(out[True, "targets"][0], out[False, "targets"][0], atol=1e-6, rtol=1e-6)
