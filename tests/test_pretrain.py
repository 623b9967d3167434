from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from keys_rl import keys as K
from keys_rl.envs import landmark_edges
from keys_rl.errors import ConfigError
from keys_rl.nn import build_actor
from keys_rl.objectives import ProxyLoss
from keys_rl.world import Ontology, WorldConfig
from keys_rl.pretrain import pretrain, proxy_batch, proxy_classes, proxy_labels, proxy_layouts, proxy_metrics

ONTO = Ontology.load("paper")
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}
CONF = Path(__file__).resolve().parent.parent / "conf"
SMALL = WorldConfig(num_poses=40, landmarks_min=8, landmarks_max=20, edges_per_landmark=8)
TINY = ["env.world.num_poses=40", "env.world.landmarks_min=8", "env.world.landmarks_max=20",
        "env.world.edges_per_landmark=8", "proxy.progress=false", "proxy.eval_batches=2", "compute.threads=1"]


def compose_pretrain(*overrides):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("pretrain", overrides=[*TINY, *overrides])


def hand_map():
    """4 poses in a chain; landmarks: sofa (seen by poses 0, 1), keys (pose 2), sofa (pose 3)."""
    sofa, keys = ONTO.class_id("sofa"), ONTO.class_id("keys")
    node_class = torch.tensor([[0, 0, 0, 0, sofa, keys, sofa, 0]])
    node_mask = torch.tensor([[True] * 7 + [False]])
    pose_mask = torch.tensor([[True] * 4 + [False] * 4])
    edges = torch.tensor([[[0, 1, 2, 4, 4, 2, 6, 0], [1, 2, 3, 0, 1, 5, 3, 0]]])  # (2, 5) stored pose-first
    edge_mask = torch.tensor([[True] * 7 + [False]])
    td = TensorDict({K.NODE_CLASS: node_class, K.NODE_MASK: node_mask, K.POSE_MASK: pose_mask,
                     K.EDGE_INDEX: edges, K.EDGE_MASK: edge_mask}, batch_size=[1])
    td.update(landmark_edges(td))
    return td, sofa, keys


def test_proxy_labels_on_hand_built_map():
    td, sofa, keys = hand_map()
    assert proxy_labels(td, torch.tensor([sofa]))[0].tolist() == [True, True, False, True] + [False] * 4
    assert proxy_labels(td, torch.tensor([keys]))[0].tolist() == [False, False, True, False] + [False] * 4
    assert not proxy_labels(td, torch.tensor([ONTO.class_id("fridge")])).any()


def test_proxy_maps_place_furniture_and_targets_uniformly_never_unseen():
    maps = proxy_layouts(64, WorldConfig(num_poses=50), ONTO, torch.Generator().manual_seed(0))
    lm = maps[K.NODE_MASK] & ~maps[K.POSE_MASK]
    placed = maps[K.NODE_CLASS][lm]
    allowed = proxy_classes(ONTO)
    assert torch.isin(placed, allowed).all()
    counts = torch.bincount(placed, minlength=len(ONTO.classes))[allowed].float()
    assert counts.min() > 0.6 * counts.mean()  # uniform over the 37 proxy classes, no room rules
    unseen = torch.tensor([ONTO.class_id(c) for c in ONTO.unseen_targets])
    assert not torch.isin(placed, unseen).any()
    # a target class appears in rooms where the ontology never puts it: no spawn rules leak in
    assert torch.isin(placed, torch.tensor([ONTO.class_id("keys")])).any()


def test_proxy_loss_decreases_and_auc_rises():
    torch.manual_seed(0)
    world = WorldConfig(num_poses=40, landmarks_min=8, landmarks_max=20)
    actor = build_actor(MODEL, None, ONTO)
    loss_fn = ProxyLoss(actor)
    opt = torch.optim.Adam(loss_fn.parameters(), lr=3e-3)
    g = torch.Generator().manual_seed(1)
    held = [proxy_batch(16, world, ONTO, torch.Generator().manual_seed(99 + i)) for i in range(4)]
    before = proxy_metrics(actor, held)
    for _ in range(300):
        loss = loss_fn(proxy_batch(16, world, ONTO, g))["loss_proxy"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    after = proxy_metrics(actor, held)
    assert after["bce"] < 0.7 * before["bce"]
    assert after["auc"] > before["auc"] + 0.1 and after["auc"] > 0.75


def test_proxy_loss_set_keys():
    td, sofa, _ = hand_map()
    td.update({K.TARGET: torch.tensor([sofa]), "my_label": proxy_labels(td, torch.tensor([sofa]))})
    loss = ProxyLoss(build_actor(MODEL, None, ONTO))
    loss.set_keys(label="my_label")
    assert loss(td)["loss_proxy"].item() > 0


def test_train_with_auto_pretraining(tmp_path):
    """`+experiment=pretrained` pre-trains once into the default location, then starts from it."""
    from hydra import compose, initialize_config_dir

    from keys_rl.store.checkpoint import load_checkpoint
    from keys_rl.pretrain import default_checkpoint
    from keys_rl.train import train

    tiny = ["env.world.num_poses=40", "env.world.landmarks_min=5", "env.world.landmarks_max=15",
            "env.world.edges_per_landmark=8", "env.unseen_ids.count=4"]
    with initialize_config_dir(config_dir=str(__import__("pathlib").Path("conf").resolve()), version_base="1.3"):
        cfg = compose("config", overrides=[*tiny, "+experiment=pretrained", f"+pretrained_dir={tmp_path / 'pre'}",
                                           "proxy.steps=30", "proxy.progress=false", "train.episodes=64",
                                           f"run_dir={tmp_path / 'run'}", "eval.episodes=20", "eval.baselines=[]",
                                           "log.plot=false", "train.progress=false"])
    path = default_checkpoint(cfg)
    assert not path.exists()
    metrics = train(cfg)
    payload = load_checkpoint(path)
    assert payload["extra"]["kind"] == "proxy_pretraining"
    # the run records the checkpoint it started from, not the config's "auto"
    assert cfg.pretrained == "auto" and metrics["training"]["pretrained"] == str(path)
    assert load_checkpoint(tmp_path / "run" / "policy.pt")["extra"]["pretrained"] == str(path)
    assert (path.parent / "pretrain_metrics.json").is_file()
    mtime = path.stat().st_mtime
    cfg.run_dir = str(tmp_path / "run2")
    train(cfg)  # reuses the checkpoint, no second pre-training
    assert path.stat().st_mtime == mtime


def test_pretrained_preset_fine_tunes_with_entropy_bonus_scratch_does_not():
    """`+experiment=pretrained` (and variant=pretrained) adds the entropy bonus and the proxy settings
    measured in the README; the scratch defaults keep entropy_coeff 0 and no proxy section."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(Path("conf").resolve()), version_base="1.3"):
        scratch = compose("config")
        pre = compose("config", overrides=["+experiment=pretrained"])
        grid = compose("config", overrides=["+experiment=paper", "variant=pretrained"])
        standalone = compose("pretrain")
        fast, paper = (compose("pretrain", overrides=[f"proxy={name}"]) for name in ("fast_transfer", "paper"))
    assert scratch.algo.entropy_coeff == 0.0 and "proxy" not in scratch and not scratch.pretrained
    for cfg in (pre, grid):  # the paper's protocol, so the published figures reproduce (docs/pretraining.md)
        assert cfg.pretrained == "auto" and cfg.algo.entropy_coeff == 0.01 and cfg.proxy == paper.proxy
    # python -m keys_rl.pretrain writes the same default checkpoint the preset reads: same proxy settings
    assert standalone.proxy == pre.proxy
    # the fast recipe is the paper's task with several query classes per map; proxy=paper is the paper's protocol
    assert fast.proxy.queries_per_map > 1 and paper.proxy.queries_per_map is None and paper.proxy.steps == 3000
    assert not paper.proxy.merge_blank_poses
    recipe = ("steps", "batch_size", "queries_per_map", "merge_blank_poses", "lr", "weight_decay", "ema")
    assert {k: v for k, v in fast.proxy.items() if k not in recipe} == {
        k: v for k, v in paper.proxy.items() if k not in recipe}  # same task, classes and held-out batches


def test_default_checkpoint_changes_with_the_proxy_settings():
    """A changed proxy setting never silently reuses a checkpoint pre-trained with other settings."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from keys_rl.pretrain import default_checkpoint

    with initialize_config_dir(config_dir=str(Path("conf").resolve()), version_base="1.3"):
        base = compose("config", overrides=["+experiment=pretrained"])
        paths = {default_checkpoint(base)}
        for ov in ("proxy.steps=100", "proxy.lr=1e-3", "proxy.classes=[furniture]", "proxy.weight_decay=0.1",
                   "proxy.batch_size=8", "proxy.queries_per_map=4", "proxy.merge_blank_poses=true",
                   "proxy=fast_transfer"):
            paths.add(default_checkpoint(compose("config", overrides=["+experiment=pretrained", ov])))
        same = [default_checkpoint(compose("config", overrides=["+experiment=pretrained", ov]))
                for ov in ("proxy.progress=false", "proxy.eval_batches=2", "proxy.eval_maps=4")]
    assert len(paths) == 9  # every setting that changes the weights changes the file
    assert set(same) == {default_checkpoint(base)}  # the progress bar and the held-out batches do not
    # the paper's protocol keeps the location it had before proxy.queries_per_map existed (same weights)
    assert str(default_checkpoint(base)).endswith("_proxy3000-ba6e64_fastest/policy.pt")  # the default mode's
    base.compute.name = "fast"  # the mode that made the first checkpoints keeps their location (the same weights)
    assert str(default_checkpoint(base)).endswith("_proxy3000-ba6e64/policy.pt")


def test_per_map_queries_share_each_map_and_draw_distinct_present_classes():
    td = proxy_batch(3, WorldConfig(num_poses=50), ONTO, torch.Generator().manual_seed(0), queries_per_map=5)
    assert td.batch_size == torch.Size([15])
    for key in (K.NODE_CLASS, K.EDGE_INDEX, K.EDGE_MASK, K.POSE_MASK):  # row b * 5 + j: map b
        rows = td[key].view(3, 5, *td[key].shape[1:])
        assert torch.equal(rows, rows[:, :1].expand_as(rows))
    query, node_class = td[K.TARGET].view(3, 5), td[K.NODE_CLASS].view(3, 5, -1)[:, 0]
    landmark = (td[K.NODE_MASK] & ~td[K.POSE_MASK]).view(3, 5, -1)[:, 0]
    for b in range(3):
        assert len(set(query[b].tolist())) == 5
        assert set(query[b].tolist()) <= set(node_class[b][landmark[b]].tolist())
    assert torch.equal(td[K.PROXY_LABEL], proxy_labels(td.clone().update(landmark_edges(td)), td[K.TARGET]))
    assert td[K.PROXY_LABEL].any(1).all()  # a present class: every row has positives


def test_per_map_queries_take_the_present_classes_first_when_there_are_too_few():
    world = WorldConfig(num_poses=30, landmarks_min=3, landmarks_max=3)
    td = proxy_batch(4, world, ONTO, torch.Generator().manual_seed(1), queries_per_map=6)
    query, nc = td[K.TARGET].view(4, 6), td[K.NODE_CLASS].view(4, 6, -1)[:, 0, world.num_poses:]
    for b in range(4):
        present = set(nc[b].tolist())
        assert set(query[b, :len(present)].tolist()) == present and len(set(query[b].tolist())) == 6
        assert torch.isin(query[b], proxy_classes(ONTO)).all()


@pytest.mark.parametrize("bad", [0, -1, True, 2.0, "8", 38])
def test_queries_per_map_must_be_null_or_a_count_of_proxy_classes(bad):
    with pytest.raises(ConfigError, match="proxy.queries_per_map"):
        proxy_batch(2, SMALL, ONTO, torch.Generator().manual_seed(0), queries_per_map=bad)


def test_the_paper_protocol_draws_the_same_minibatches_as_before_the_fast_recipe():
    """Integer fingerprint (query class, positives) of the first minibatches of seed 0, recorded with the code
    before ``queries_per_map`` existed: proxy=paper reproduces its checkpoints."""
    g = torch.Generator().manual_seed(0)
    batches = [proxy_batch(4, SMALL, ONTO, g) for _ in range(4)]
    assert [(int(td[K.TARGET][0]), int(td[K.PROXY_LABEL].sum())) for td in batches] == [(8, 3), (25, 8), (1, 3), (37, 4)]
    assert all(bool((td[K.TARGET] == td[K.TARGET][0]).all()) for td in batches)


def test_same_seed_same_checkpoint_and_the_held_out_batches_do_not_depend_on_the_recipe(tmp_path):
    runs = {}
    fast = "proxy=fast_transfer"
    for name, ov in (("a", [fast]), ("b", [fast]), ("seed1", [fast, "seed=1"]),
                     ("paper", ["proxy=paper", "proxy.batch_size=3"])):
        metrics = pretrain(compose_pretrain(*ov, "proxy.steps=15", f"output={tmp_path / name / 'policy.pt'}"))
        runs[name] = (metrics, torch.load(tmp_path / name / "policy.pt", weights_only=False)["state_dict"])
    (ma, a), (mb, b), (_, c) = runs["a"], runs["b"], runs["seed1"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert ma["after"] == mb["after"]
    assert not all(torch.equal(a[k], c[k]) for k in a if k != "class_vectors")
    # the same initial network scored on the same held-out poses, whatever the training recipe's batch size
    assert runs["paper"][0]["before"] == ma["before"]


def test_merging_blank_poses_is_refused_for_a_deeper_gcn(tmp_path):
    cfg = compose_pretrain("proxy=fast_transfer", "proxy.merge_blank_poses=true", "model.gcn_channels=[32,32]",
                           f"output={tmp_path / 'p.pt'}")
    with pytest.raises(ConfigError, match="proxy.merge_blank_poses"):
        pretrain(cfg)
