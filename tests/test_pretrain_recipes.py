"""The proxy-recipe knobs of issue #19's transfer work that paid: ``proxy.ema`` and ``proxy.weight_decay``
(``proxy=fast_transfer``; ``proxy.lr_final`` and ``proxy.label_smoothing`` were removed in issue #31).

Each is off in ``proxy=paper`` (so its checkpoints and their location stay as they were) and enters the
automatic checkpoint name only when set.
"""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from keys_rl.errors import ConfigError
from keys_rl.nn import build_actor, policy_net
from keys_rl.pretrain import default_checkpoint, pretrain
from keys_rl.world import Ontology

from test_pretrain import compose_pretrain

ONTO = Ontology.load("paper")
CONF = Path(__file__).resolve().parent.parent / "conf"


def _weights(path):
    return torch.load(path, weights_only=False)["state_dict"]


def test_ema_saves_the_exponential_average_of_the_weights(tmp_path):
    """After one step the average is ``d * initial + (1 - d) * stepped``, and the run stays deterministic."""
    runs = {}
    for name, ov in (("last", ["proxy.ema=null"]), ("ema", ["proxy.ema=0.75"]), ("ema2", ["proxy.ema=0.75"])):
        out = f"output={tmp_path / name / 'policy.pt'}"
        pretrain(compose_pretrain("proxy=fast_transfer", "proxy.steps=1", *ov, out))
        runs[name] = _weights(tmp_path / name / "policy.pt")
    cfg = compose_pretrain("proxy=fast_transfer")
    torch.manual_seed(cfg.seed)  # pretrain() builds its network right after seeding: the initial weights
    initial = policy_net(build_actor(cfg.model, cfg.vocab, ONTO)).state_dict()  # what checkpoints hold
    trained = [k for k in initial if not torch.equal(runs["last"][k], initial[k])]
    assert trained  # one Adam step moved the weights
    for k in trained:
        torch.testing.assert_close(runs["ema"][k], 0.75 * initial[k] + 0.25 * runs["last"][k])
        assert torch.equal(runs["ema"][k], runs["ema2"][k])


@pytest.mark.parametrize("override", ["proxy.ema=1.0", "proxy.ema=0"])
def test_bad_recipe_knobs_are_refused_before_training(tmp_path, override):
    with pytest.raises(ConfigError, match=override.split("=")[0]):
        pretrain(compose_pretrain("proxy.steps=1", override, f"output={tmp_path / 'p.pt'}"))
    assert not (tmp_path / "p.pt").exists()


def test_the_knobs_name_a_new_checkpoint_only_when_set():
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        base = compose("config", overrides=["+experiment=pretrained"])
        unset = [default_checkpoint(compose("config", overrides=["+experiment=pretrained", ov]))
                 for ov in ("proxy.ema=null", "proxy.weight_decay=0.0")]
        changed = {default_checkpoint(compose("config", overrides=["+experiment=pretrained", ov]))
                   for ov in ("proxy.ema=0.99", "proxy.weight_decay=0.1")}
    assert set(unset) == {default_checkpoint(base)}
    assert str(default_checkpoint(base)).endswith("_proxy3000-ba6e64_fastest/policy.pt")  # the paper's, in this mode
    assert len(changed) == 2 and default_checkpoint(base) not in changed


# the former proxy=fast (removed in issue #31): proxy=fast_transfer without its weight decay and weight average
FORMER_FAST = ("proxy=fast_transfer", "proxy.weight_decay=0.0", "proxy.ema=null")


def test_fast_transfer_preset_has_weight_decay_and_ema_and_is_deterministic(tmp_path):
    """``proxy=fast_transfer``: the former ``proxy=fast`` plus ``weight_decay`` and ``ema``; its own checkpoint
    location (the former ``proxy=fast``'s is still reached without those two); the same seed gives the same
    checkpoint, and not the one without them."""
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        preset = compose("pretrain", overrides=["proxy=fast_transfer"]).proxy
        recipes = {"paper": ["proxy=paper"], "fast": FORMER_FAST, "fast_transfer": FORMER_FAST[:1]}
        where = {name: default_checkpoint(compose("config", overrides=["+experiment=pretrained", *ov]))
                 for name, ov in recipes.items()}
    assert preset.weight_decay > 0 and 0 < preset.ema < 1
    assert len(set(where.values())) == 3  # never reuses the paper's or the former fast recipe's checkpoint
    assert "_proxy500-adfb68" in str(where["fast"])  # the former proxy=fast's settings hash, as before
    assert "_proxy500-f76400" in str(where["fast_transfer"])  # its settings hash, as before
    runs = {}
    for name, recipe in (("a", FORMER_FAST[:1]), ("b", FORMER_FAST[:1]), ("fast", FORMER_FAST)):
        pretrain(compose_pretrain(*recipe, "proxy.steps=15", f"output={tmp_path / name / 'policy.pt'}"))
        runs[name] = _weights(tmp_path / name / "policy.pt")
    assert runs["a"].keys() == runs["b"].keys() and all(torch.equal(runs["a"][k], runs["b"][k]) for k in runs["a"])
    assert not all(torch.equal(runs["a"][k], runs["fast"][k]) for k in runs["a"])
