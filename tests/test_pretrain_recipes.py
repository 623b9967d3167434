"""The proxy-recipe knobs of issue #19's transfer work: ``proxy.ema``, ``proxy.lr_final``, ``proxy.label_smoothing``.

Each is off in ``proxy=paper`` (so its checkpoints and their location stay as they were) and enters the
automatic checkpoint name only when set.
"""

import math
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from keys_rl import keys as K
from keys_rl.errors import ConfigError
from keys_rl.nn import build_actor, policy_net
from keys_rl.objectives import ProxyLoss
from keys_rl.pretrain import _lr_schedule, default_checkpoint, pretrain, proxy_batch
from keys_rl.world import Ontology, WorldConfig

from test_pretrain import compose_pretrain

ONTO = Ontology.load("paper")
CONF = Path(__file__).resolve().parent.parent / "conf"


def _weights(path):
    return torch.load(path, weights_only=False)["state_dict"]


def test_ema_saves_the_exponential_average_of_the_weights(tmp_path):
    """After one step the average is ``d * initial + (1 - d) * stepped``, and the run stays deterministic."""
    runs = {}
    for name, ov in (("last", []), ("ema", ["proxy.ema=0.75"]), ("ema2", ["proxy.ema=0.75"])):
        pretrain(compose_pretrain("proxy=fast", "proxy.steps=1", *ov, f"output={tmp_path / name / 'policy.pt'}"))
        runs[name] = _weights(tmp_path / name / "policy.pt")
    cfg = compose_pretrain("proxy=fast")
    torch.manual_seed(cfg.seed)  # pretrain() builds its network right after seeding: the initial weights
    initial = policy_net(build_actor(cfg.model, cfg.vocab, ONTO)).state_dict()  # what checkpoints hold
    trained = [k for k in initial if not torch.equal(runs["last"][k], initial[k])]
    assert trained  # one Adam step moved the weights
    for k in trained:
        torch.testing.assert_close(runs["ema"][k], 0.75 * initial[k] + 0.25 * runs["last"][k])
        assert torch.equal(runs["ema"][k], runs["ema2"][k])


def test_lr_final_decays_the_rate_by_a_cosine_to_it():
    net = torch.nn.Linear(2, 1)
    optim = torch.optim.Adam(net.parameters(), lr=2e-2)
    schedule = _lr_schedule(optim, {"lr": 2e-2, "lr_final": 3e-3, "steps": 10})
    rates = []
    for _ in range(10):
        optim.step()
        schedule.step()
        rates.append(optim.param_groups[0]["lr"])
    cosine = [3e-3 + (2e-2 - 3e-3) * (1 + math.cos(math.pi * t / 10)) / 2 for t in range(1, 11)]
    assert rates == pytest.approx(cosine) and rates[-1] == pytest.approx(3e-3)
    assert _lr_schedule(optim, {"lr": 2e-2, "lr_final": None, "steps": 10}) is None  # the paper: constant
    with pytest.raises(ConfigError, match="proxy.lr_final"):
        _lr_schedule(optim, {"lr": 2e-2, "lr_final": 0.1, "steps": 10})


def test_label_smoothing_is_bce_against_the_smoothed_labels():
    torch.manual_seed(0)
    actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, ONTO)
    td = proxy_batch(3, WorldConfig(num_poses=40, landmarks_min=8, landmarks_max=20), ONTO,
                     torch.Generator().manual_seed(0))
    logits = ProxyLoss.pose_logits(actor, td)[td[K.POSE_MASK]]
    label = td[K.PROXY_LABEL][td[K.POSE_MASK]].float()
    expected = torch.nn.functional.binary_cross_entropy_with_logits(logits, label * 0.8 + 0.1)
    torch.testing.assert_close(ProxyLoss(actor, label_smoothing=0.2)(td)["loss_proxy"], expected)
    assert not torch.allclose(ProxyLoss(actor)(td)["loss_proxy"], expected)
    with pytest.raises(ConfigError, match="proxy.label_smoothing"):
        ProxyLoss(actor, label_smoothing=1.0)


@pytest.mark.parametrize("override", ["proxy.ema=1.0", "proxy.ema=0", "proxy.lr_final=1.0"])
def test_bad_recipe_knobs_are_refused_before_training(tmp_path, override):
    with pytest.raises(ConfigError, match=override.split("=")[0]):
        pretrain(compose_pretrain("proxy.steps=1", override, f"output={tmp_path / 'p.pt'}"))
    assert not (tmp_path / "p.pt").exists()


def test_the_knobs_name_a_new_checkpoint_only_when_set():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        base = compose("config", overrides=["+experiment=pretrained"])
        unset = [default_checkpoint(compose("config", overrides=["+experiment=pretrained", ov]))
                 for ov in ("proxy.ema=null", "proxy.lr_final=null", "proxy.label_smoothing=0.0")]
        changed = {default_checkpoint(compose("config", overrides=["+experiment=pretrained", ov]))
                   for ov in ("proxy.ema=0.99", "proxy.lr_final=1e-3", "proxy.label_smoothing=0.1")}
    assert set(unset) == {default_checkpoint(base)}
    assert str(default_checkpoint(base)).endswith("_proxy3000-ba6e64/policy.pt")  # the paper's location, as before
    assert len(changed) == 3 and default_checkpoint(base) not in changed


def test_fast_transfer_preset_is_fast_with_weight_decay_and_ema_and_deterministic(tmp_path):
    """``proxy=fast_transfer``: ``proxy=fast`` plus ``weight_decay`` and ``ema`` only; its own checkpoint
    location; the same seed gives the same checkpoint, and not ``proxy=fast``'s."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        fast, preset = (compose("pretrain", overrides=[f"proxy={name}"]).proxy for name in ("fast", "fast_transfer"))
        where = {name: default_checkpoint(compose("config", overrides=["+experiment=pretrained", f"proxy={name}"]))
                 for name in ("paper", "fast", "fast_transfer")}
    assert {k for k in preset if preset[k] != fast[k]} == {"weight_decay", "ema"}
    assert preset.weight_decay > 0 and 0 < preset.ema < 1
    assert len(set(where.values())) == 3  # never reuses the paper's or the fast recipe's checkpoint
    runs = {}
    for name, recipe in (("a", "fast_transfer"), ("b", "fast_transfer"), ("fast", "fast")):
        pretrain(compose_pretrain(f"proxy={recipe}", "proxy.steps=15", f"output={tmp_path / name / 'policy.pt'}"))
        runs[name] = _weights(tmp_path / name / "policy.pt")
    assert runs["a"].keys() == runs["b"].keys() and all(torch.equal(runs["a"][k], runs["b"][k]) for k in runs["a"])
    assert not all(torch.equal(runs["a"][k], runs["fast"][k]) for k in runs["a"])
