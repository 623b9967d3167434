"""PyGPolicyNet (model=pyg): the GCN special case, every layer, collectors, checkpoints, training end to end."""

import copy
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from conftest import TINY_WORLD
from torchrl.collectors import Collector

from keys_rl import SemanticMapEnv
from keys_rl.store.checkpoint import CheckpointMismatchError, load_checkpoint, load_policy, save_checkpoint
from keys_rl.errors import ConfigError
from keys_rl.evaluate import episode_cached
from keys_rl.store.jsonio import plain
from keys_rl.nn import CONVS, HETERO_CONVS, MODELS, EpisodeParamsCache, PyGPolicyNet, build_net, make_actor, policy_net
from keys_rl.query import query
from keys_rl.world import Ontology, load_map

pytestmark = pytest.mark.floats  # float results of two computations: .ci/run runs these again under other kernels

ROOT = Path(__file__).resolve().parent.parent
TINY = ["env.world.num_poses=60", "env.world.landmarks_min=8", "env.world.landmarks_max=24",
        "env.world.max_visibility=8", "env.world.edges_per_landmark=8"]
KEYS = ("node_class", "edge_index", "edge_mask", "target", "action_mask")
HEADS = {"GATConv": 4, "GATv2Conv": 2, "TransformerConv": 2}
#: every layer, homogeneous, and every layer that takes feature pairs, heterogeneous
VARIANTS = [(c, False) for c in CONVS] + [(c, True) for c in HETERO_CONVS]


def compose_cfg(*overrides):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose("config", overrides=list(overrides))


def pyg(vectors, conv="GCNConv", **kw):
    return build_net({"name": "pyg", "conv": conv, "heads": HEADS.get(conv, 1), **kw}, vectors)


@pytest.fixture(scope="module")
def obs():
    """Observations of 6 rows: 4 fresh layouts, then rows 0 and 1's maps again (shared maps)."""
    env = SemanticMapEnv(batch_size=6, seed=3, fresh_layouts=True, world=TINY_WORLD)
    td = env.reset()
    for key in ("node_class", "edge_index", "edge_mask", "node_mask", "pose_mask", "action_mask"):
        td[key][4:] = td[key][:2]
    td["action_mask"][1, :5] = False  # a visited pose or two: the mask is no longer the pose mask
    return td


@pytest.mark.parametrize("layers", [1, 2])
def test_pyg_gcnconv_is_model_gcn_with_the_same_weights(obs, vectors, layers):
    """model=pyg model.conv=GCNConv model.layers=L and model=gcn model.gcn_channels=[64]*L: same state_dict, same logits."""
    gcn = build_net({"name": "gcn", "gcn_channels": [64] * layers}, vectors)
    net = pyg(vectors, layers=layers)
    assert list(net.state_dict()) == list(gcn.state_dict())  # the same names and order: load both ways
    net.load_state_dict(gcn.state_dict())
    args, mask = [obs[k] for k in KEYS], obs["action_mask"]
    ref, out = gcn(*args), net(*args)
    assert torch.allclose(out[mask], ref[mask], atol=1e-5, rtol=1e-4)
    assert bool((out[~mask] == 0).all())
    gcn.zero_grad(), net.zero_grad()
    (ref[mask].square().sum()).backward(), (out[mask].square().sum()).backward()
    for (name, a), b in zip(gcn.named_parameters(), net.parameters()):
        assert torch.allclose(a.grad, b.grad, atol=1e-4, rtol=1e-3), name
    # the reverse direction: the trained PyG weights run on the fast path
    gcn.load_state_dict(net.state_dict())
    assert torch.allclose(gcn(*args)[mask], out[mask], atol=1e-5, rtol=1e-4)


@pytest.mark.parametrize("conv,hetero", VARIANTS, ids=[f"{c}{'-hetero' if h else ''}" for c, h in VARIANTS])
def test_every_layer_gives_episode_static_logits_and_gradients(obs, vectors, conv, hetero):
    """Logits only on allowed nodes, the same whatever the mask (map + target only), rows of one map
    as on their own, every weight trained."""
    torch.manual_seed(0)
    net = pyg(vectors, conv, layers=2, hetero=hetero)
    args, mask = [obs[k] for k in KEYS], obs["action_mask"]
    out = net(*args)
    assert out.shape == mask.shape and bool((out[~mask] == 0).all()) and bool(out[mask].isfinite().all())
    full = net(*args[:4], obs["pose_mask"])  # a larger mask: the same logits where both allow
    assert torch.allclose(full[mask], out[mask], atol=1e-5)
    alone = net(*(a[4:5] for a in args))  # row 4 holds row 0's map: computed without the others
    assert torch.allclose(alone[0], out[4], atol=1e-5)
    assert not torch.allclose(out[0][mask[0]], net(*args[:3], (args[3] + 1) % 5, mask)[0][mask[0]])  # reads the target
    out[mask].sum().backward()
    grads = {n: p.grad for n, p in net.named_parameters()}
    assert all(g is not None and bool(g.isfinite().all()) for g in grads.values())
    trained = {n for n, g in grads.items() if bool(g.abs().sum() > 0)}
    if not hetero:
        assert trained == set(grads)
    else:  # weights that only ever see zero pose features, or feed landmark outputs no logit reads, stay at 0
        assert {n for n in grads if n.startswith("mlp.")} <= trained
        assert any(n.startswith("convs.0.conv.landmark__seen_from__pose.") for n in trained)


def test_done_rows_get_no_logits_and_blind_nets_ignore_the_target(obs, vectors):
    net = pyg(vectors, "SAGEConv")
    args = [obs[k] for k in KEYS]
    done = torch.tensor([[True], [False], [False], [False], [False], [True]])
    out = net(*args, done)
    assert bool((out[done[:, 0]] == 0).all())
    # the rows not done: the full batch's logits, to float rounding (a smaller batch may take other BLAS kernels)
    torch.testing.assert_close(out[~done[:, 0]], net(*args)[~done[:, 0]], rtol=1e-5, atol=1e-5)
    blind = pyg(vectors, "SAGEConv", target_blind=True)
    # the target changes nothing but the (map, target) pairs the head runs on, so another batch shape: float rounding
    torch.testing.assert_close(blind(*args), blind(*args[:3], torch.zeros_like(args[3]), args[4]), rtol=1e-5, atol=1e-6)


def test_config_errors_name_the_choices(vectors):
    with pytest.raises(ConfigError, match="model.conv='GCNconv'.*GCNConv, GraphConv, SAGEConv, GATConv, GATv2Conv, "
                                          "GINConv, TransformerConv"):
        build_net({"name": "pyg", "conv": "GCNconv"}, vectors)
    with pytest.raises(ConfigError, match="model.name='pyG'.*" + ", ".join(MODELS)):
        build_net({"name": "pyG"}, vectors)
    for conv in ("GCNConv", "GATConv"):
        with pytest.raises(ConfigError, match=f"model.conv='{conv}'.*model.hetero=true.*" + ", ".join(HETERO_CONVS)):
            build_net({"name": "pyg", "conv": conv, "hetero": True}, vectors)
    with pytest.raises(ConfigError, match="model.heads=3.*divisor of model.channels=64"):
        build_net({"name": "pyg", "conv": "GATConv", "heads": 3}, vectors)
    with pytest.raises(ConfigError, match="model.heads=4.*SAGEConv has no attention heads"):
        build_net({"name": "pyg", "conv": "SAGEConv", "heads": 4}, vectors)
    with pytest.raises(ConfigError, match="model.conv_kwargs"):
        build_net({"name": "pyg", "conv": "SAGEConv", "conv_kwargs": {"no_such_argument": 1}}, vectors)
    with pytest.raises(ConfigError, match="model.layers=0"):
        build_net({"name": "pyg", "layers": 0}, vectors)
    assert compose_cfg("model=pyg", "model.conv=GINConv").model.conv == "GINConv"  # conf/model/pyg.yaml composes


@pytest.mark.parametrize("hetero", [False, True])
def test_a_pyg_actor_runs_inside_a_torchrl_collector(vectors, tiny_world, hetero):
    """TorchRL's collectors deep-copy policies (pytorch/rl#2679 broke that for PyG layers once)."""
    torch.manual_seed(0)
    env = SemanticMapEnv(batch_size=4, seed=0, world=tiny_world)
    actor = make_actor(pyg(vectors, "TransformerConv" if hetero else "GATConv", hetero=hetero))
    twin = copy.deepcopy(actor)
    td = env.reset()
    assert torch.equal(twin(td.clone())["logits"], actor(td.clone())["logits"])
    collector = Collector(env, actor, frames_per_batch=40, total_frames=80, auto_register_policy_transforms=True)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].shape == torch.Size([4, 10])
    for batch in batches:
        allowed = batch["action_mask"].gather(-1, batch["action"].unsqueeze(-1)).squeeze(-1)
        assert bool(allowed.all())  # every sampled goal was an allowed pose


@pytest.mark.parametrize("model", [{"conv": "GATConv", "heads": 4, "layers": 2}, {"conv": "SAGEConv", "hetero": True}])
def test_checkpoint_records_the_architecture_and_refuses_another(tmp_path, vectors, model):
    onto = Ontology.load("paper")
    cfg = {"name": "pyg", **model}
    actor = make_actor(build_net(cfg, vectors))
    path = save_checkpoint(tmp_path / "p.pt", actor, model_cfg=cfg, vocab_cfg=None, ontology=onto)
    assert load_checkpoint(path)["model"] == {**compose_cfg("model=pyg").model, **model}  # every field of pyg.yaml
    loaded = load_policy(path, model_cfg=cfg, ontology=onto)
    assert type(policy_net(loaded)) is PyGPolicyNet
    td = SemanticMapEnv(batch_size=3, seed=1).reset()
    assert torch.equal(policy_net(loaded)(*[td[k] for k in KEYS]), policy_net(actor)(*[td[k] for k in KEYS]))
    with pytest.raises(CheckpointMismatchError, match=r"model\.layers.*3"):
        load_policy(path, model_cfg={**cfg, "layers": 3})
    with pytest.raises(CheckpointMismatchError, match=r"model\.name.*'pyg'.*'gcn'"):
        load_policy(path, model_cfg={"name": "gcn"})
    assert isinstance(episode_cached(loaded), EpisodeParamsCache)  # evaluation runs it once per episode


def test_train_gat_end_to_end_then_query_the_checkpoint(tmp_path):
    """python -m keys_rl.train model=pyg model.conv=GATConv, tiny: trains, evaluates, saves, reproduces, answers a query."""
    from keys_rl.train import train

    def run(d):
        return train(compose_cfg(*TINY, "model=pyg", "model.conv=GATConv", "model.heads=4", f"run_dir={d}",
                                 "train.episodes=128", "train.batch_size=32", "train.progress=false", "log.every=64",
                                 "eval.episodes=64", "eval.batch_size=64", "eval.env_sets=[train,unseen_env]",
                                 "eval.baselines=[]", "log.plot=false", "log.logger=none", "compute.threads=1"))

    first, again = run(tmp_path / "a"), run(tmp_path / "b")
    assert first["training"]["episodes"] == 128 and 0.0 <= first["train"]["success_rate"] <= 1.0
    evaluated = [plain({k: v for k, v in r["unseen_env"].items() if k != "policy"}) for r in (first, again)]  # NaN: None
    assert first["curve"] == again["curve"] and evaluated[0] == evaluated[1]
    payload = load_checkpoint(first["checkpoint"])
    assert payload["model"]["conv"] == "GATConv" and payload["model"]["heads"] == 4
    states = [load_checkpoint(r["checkpoint"])["state_dict"] for r in (first, again)]
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    result = query(load_map(ROOT / "examples" / "apartment.json", "paper"), "wallet", first["checkpoint"])
    assert result.probabilities.shape == (32,) and abs(float(result.probabilities.sum()) - 1.0) < 1e-5
