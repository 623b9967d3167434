import torch
from tensordict import TensorDict

from keys_rl import keys as K
from keys_rl.envs import landmark_edges
from keys_rl.nn import build_actor
from keys_rl.objectives import ProxyLoss
from keys_rl.world import Ontology, WorldConfig
from keys_rl.pretrain import proxy_batch, proxy_classes, proxy_labels, proxy_layouts, proxy_metrics

ONTO = Ontology.load("paper")
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}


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

    from keys_rl.checkpoint import load_checkpoint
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
    assert scratch.loss.entropy_coeff == 0.0 and "proxy" not in scratch and not scratch.pretrained
    for cfg in (pre, grid):
        assert cfg.pretrained == "auto" and cfg.loss.entropy_coeff == 0.01 and cfg.proxy.steps == 3000
    # python -m keys_rl.pretrain writes the same default checkpoint the preset reads: same proxy settings
    assert standalone.proxy == pre.proxy


def test_default_checkpoint_changes_with_the_proxy_settings():
    """A changed proxy setting never silently reuses a checkpoint pre-trained with other settings."""
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    from keys_rl.pretrain import default_checkpoint

    with initialize_config_dir(config_dir=str(Path("conf").resolve()), version_base="1.3"):
        base = compose("config", overrides=["+experiment=pretrained"])
        paths = {default_checkpoint(base)}
        for ov in ("proxy.steps=100", "proxy.lr=1e-3", "proxy.classes=[furniture]", "proxy.pos_weight=2.0",
                   "proxy.batch_size=8"):
            paths.add(default_checkpoint(compose("config", overrides=["+experiment=pretrained", ov])))
        same = default_checkpoint(compose("config", overrides=["+experiment=pretrained", "proxy.progress=false"]))
    assert len(paths) == 6  # every setting that changes the weights changes the file
    assert same == default_checkpoint(base)  # the progress bar does not
    assert "_proxy3000-" in str(default_checkpoint(base))
