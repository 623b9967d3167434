"""The evaluation protocol, its metrics, and the ``python -m keys_rl.evaluate`` CLI."""

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type

from conftest import run_evaluate_cli

import keys_rl.evaluate.run
from keys_rl import keys as K
from keys_rl.baselines import RandomPolicy, make_baseline
from keys_rl.envs import make_env
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.evaluate import evaluate, needs_privileged
from keys_rl.evaluate.episodes import run_episodes, summarize
from keys_rl.nn import build_actor, policy_net
from keys_rl.world import Ontology, WorldConfig, environment, landmark_probs, load_map

ROOT = Path(__file__).resolve().parent.parent
REQUIRED = ("policy", "env_set", "episodes", "success_rate", "success_std", "steps_to_target", "steps_std",
            "per_class", "fresh_layouts", "env_ids")


@pytest.fixture
def env_cfg(tiny_world):
    cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    cfg.world = OmegaConf.merge(cfg.world, tiny_world)
    cfg.unseen_ids.count = 7
    return cfg


def _run(env_cfg, policy, env_set="train", seed=0, episodes=50, batch=20, **kw):
    env = make_env(env_cfg, env_set, batch_size=batch, seed=seed, privileged=True, **kw)
    return run_episodes(env, make_baseline(policy, seed=seed), episodes, progress=False)


def test_results_shapes_and_semantics(env_cfg):
    r = _run(env_cfg, "random", episodes=45, batch=20)  # 3 waves, the last one cut to 5 rows
    assert [r[k].shape for k in ("success", "steps", "target", "env_id")] == [(45,)] * 4
    assert r["success"].dtype == torch.bool and r["steps"].dtype == torch.long
    assert ((r["steps"] >= 1) & (r["steps"] <= 10)).all()
    assert (r["steps"][~r["success"]] == 10).all()  # a failure uses the whole budget
    assert 0 < r["success"].float().mean() < 1 and (r["env_id"] == 0).all() and not bool(r["fresh_layouts"])


def test_same_seed_same_results_other_seed_other_results(env_cfg):
    a, b = _run(env_cfg, "oracle", seed=3), _run(env_cfg, "oracle", seed=3)
    assert all(torch.equal(a[k], b[k]) for k in ("success", "steps", "target", "env_id"))
    c = _run(env_cfg, "oracle", seed=4)
    assert not torch.equal(a["target"], c["target"])


def test_policies_see_the_same_episodes(env_cfg):
    """Env RNG use does not depend on the policy: random and oracle play the same targets and ids."""
    runs = [_run(env_cfg, p, env_set="unseen_env", seed=1, episodes=60, batch=14) for p in ("random", "oracle")]
    assert torch.equal(runs[0]["target"], runs[1]["target"])
    assert torch.equal(runs[0]["env_id"], runs[1]["env_id"])
    assert set(runs[0]["env_id"].tolist()) == set(range(1000, 1007))  # rows cycle through the held-out ids
    assert runs[1]["success"].float().mean() > runs[0]["success"].float().mean()
    # a prefix of episodes does not depend on how many episodes follow
    short = _run(env_cfg, "random", env_set="unseen_env", seed=1, episodes=28, batch=14)
    assert torch.equal(short["target"], runs[0]["target"][:28])


def test_oracle_beats_oracle_paper_beats_random(env_cfg):
    m = {p: evaluate(p, env_cfg, "train", 300, seed=0, batch_size=100, progress=False) for p in
         ("random", "oracle_paper", "oracle")}
    assert m["random"]["success_rate"] < m["oracle_paper"]["success_rate"] <= m["oracle"]["success_rate"]
    assert m["oracle"]["steps_to_target"] < m["oracle_paper"]["steps_to_target"] < m["random"]["steps_to_target"]
    assert all(k in m["oracle"] for k in REQUIRED) and m["oracle"]["policy"] == "oracle"


def test_summarize_hand_made_results():
    onto = Ontology.load("paper")
    keys, milk = onto.class_id("keys"), onto.class_id("milk")
    results = {
        "success": torch.tensor([True, False, True, True, False]),
        "steps": torch.tensor([2, 10, 4, 1, 10]),
        "target": torch.tensor([keys, keys, keys, milk, milk]),
        "env_id": torch.tensor([3, 3, 5, 5, 5]),
    }
    m = summarize(results, onto, "random", "train", extra={"seed": 7})
    assert m["episodes"] == 5 and m["success_rate"] == pytest.approx(0.6)
    assert m["success_std"] == pytest.approx((0.6 * 0.4) ** 0.5)
    assert m["steps_to_target"] == pytest.approx(7 / 3)  # successful episodes only
    assert m["per_class"]["keys"]["episodes"] == 3
    assert m["per_class"]["keys"]["success_rate"] == pytest.approx(2 / 3)
    assert m["per_class"]["keys"]["steps_to_target"] == pytest.approx(3.0)
    assert m["per_class"]["milk"]["success_rate"] == 0.5 and m["per_class"]["milk"]["steps_to_target"] == 1.0
    assert list(m["per_class"]) == ["milk", "keys"]  # ontology order
    assert m["per_env"]["5"]["episodes"] == 3 and m["env_ids"] == [3, 5]
    assert m["seed"] == 7 and m["policy"] == "random" and m["fresh_layouts"] is None
    json.dumps(m)


def test_deterministic_flag_sets_exploration_type(env_cfg):
    seen = []

    class Probe(TensorDictModuleBase):
        in_keys, out_keys = [K.ACTION_MASK], [K.ACTION]

        def __init__(self):
            super().__init__()
            self.inner = RandomPolicy(seed=0)

        def forward(self, td):
            seen.append(exploration_type())
            return self.inner(td)

    env = make_env(env_cfg, batch_size=4)
    run_episodes(env, Probe(), 4, progress=False)
    run_episodes(env, Probe(), 4, progress=False, deterministic=True)
    assert seen[0] == ExplorationType.RANDOM and seen[-1] == ExplorationType.DETERMINISTIC


def test_checkpoint_hook(env_cfg, tmp_path, monkeypatch):
    ckpt = tmp_path / "policy.pt"
    ckpt.write_bytes(b"fake")
    with pytest.raises(KeysRLError, match="weights-only torch file"):  # a file: read by keys_rl.store.checkpoint
        evaluate(str(ckpt), env_cfg, "train", 10, seed=0, batch_size=10, progress=False)
    with monkeypatch.context() as patch:
        patch.setattr(keys_rl.evaluate.run, "load_policy", lambda path, device="cpu", **kw: RandomPolicy(seed=0))
        m = evaluate(str(ckpt), env_cfg, "train", 10, seed=0, batch_size=10, progress=False)
    assert m["policy"] == str(ckpt) and m["episodes"] == 10
    with pytest.raises(ConfigError, match="no file"):
        evaluate(str(tmp_path / "missing.pt"), env_cfg, "train", 10, seed=0, batch_size=10, progress=False)


def _cli(*overrides, tmp_path):
    return run_evaluate_cli(*overrides, tmp_path=tmp_path, episodes=40)


def test_cli_writes_metrics(tmp_path):
    proc = _cli("policy=oracle", "eval.env_set=unseen_env", tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert all(k in m for k in REQUIRED)
    assert m["policy"] == "oracle" and m["env_set"] == "unseen_env" and m["episodes"] == 40
    assert sum(c["episodes"] for c in m["per_class"].values()) == 40
    assert m["env_ids"][0] == 1000 and m["fresh_layouts"] is False and m["config"]["eval"]["episodes"] == 40
    assert "steps to target" in proc.stdout and "oracle" in proc.stdout


def test_cli_unknown_policy_is_one_paragraph_exit_2(tmp_path):
    proc = _cli("policy=orakle", tmp_path=tmp_path)
    assert proc.returncode == 2
    err = proc.stderr.strip()
    assert "Traceback" not in proc.stderr and "orakle" in err and "did you mean policy=oracle" in " ".join(err.split())
    assert "\n\n" not in err and err.startswith("error:")


def test_privileged_scores_cost_no_randomness(env_cfg):
    """evaluate() drops the oracle scores for policies that do not read them: same episodes either way."""
    assert not needs_privileged(make_baseline("random")) and needs_privileged(make_baseline("oracle_paper"))
    runs = [run_episodes(make_env(env_cfg, batch_size=16, seed=2, privileged=p), make_baseline("random"), 32,
                         progress=False) for p in (False, True)]
    assert all(torch.equal(runs[0][k], runs[1][k]) for k in ("success", "steps", "target", "env_id"))


def test_episode_cache_gives_identical_evaluation(monkeypatch):
    """Learned policies are evaluated with logits cached per episode: same episodes, same numbers."""
    import keys_rl.evaluate.run as ev
    from omegaconf import OmegaConf

    from keys_rl.nn import EpisodeParamsCache, build_actor
    from keys_rl.world import Ontology

    torch.manual_seed(0)
    actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, Ontology.load("paper"))
    assert isinstance(ev.episode_cached(actor), EpisodeParamsCache)
    env_cfg = OmegaConf.load("conf/env/paper.yaml")
    env_cfg.world.num_poses, env_cfg.world.landmarks_max, env_cfg.world.landmarks_min = 120, 40, 10
    runs = []
    for wrap in (ev.episode_cached, lambda p, compute=None: p):
        monkeypatch.setattr(ev, "episode_cached", wrap)
        torch.manual_seed(1)
        runs.append(ev.evaluate(actor, env_cfg, "train", 200, seed=0, batch_size=100, progress=False))
    assert runs[0]["success_rate"] == runs[1]["success_rate"] and runs[0]["steps_to_target"] == runs[1]["steps_to_target"]
    import json  # NaN-aware: a class without successes has steps_to_target NaN, and NaN != NaN

    assert json.dumps(runs[0]["per_class"], sort_keys=True) == json.dumps(runs[1]["per_class"], sort_keys=True)


# ------------------------------------------------------------------ real maps: extra classes, unseen landmarks
APARTMENT = ROOT / "examples" / "apartment.json"
PAPER_ENV = ROOT / "conf" / "env" / "paper.yaml"


def _apartment(**change):
    data = json.loads(APARTMENT.read_text())
    for key, extra in change.items():
        data[key] = extra(data[key]) if callable(extra) else extra
    return data


def _with_lamp(data=None):
    """The apartment with one lamp (a class outside the ontology) seen from the first two poses."""
    data = data or _apartment()
    data["landmarks"].append({"id": "lamp-1", "class": "lamp"})
    data["visibility"] += [{"landmark": "lamp-1", "pose": data["poses"][i]["id"]} for i in (0, 1)]
    return data


@pytest.mark.parametrize("policy", ["oracle", "oracle_paper", "random", "learned"])
def test_a_map_with_a_class_outside_the_ontology_is_evaluated(policy, tmp_path):
    """One lamp no longer makes evaluate refuse the map: it is an extra class, never a spawn site; a learned policy
    reads its word vector (its table grows by one row, the caller's policy is untouched)."""
    cfg = OmegaConf.load(PAPER_ENV)
    smap = load_map(_with_lamp(), "paper")
    module = policy
    if policy == "learned":
        module = build_actor({"gcn_channels": [16], "mlp_channels": [16]}, {"source": "bundled"}, Ontology.load("paper"))
    out = evaluate(module, cfg, "train", 40, seed=0, batch_size=40, progress=False, map=smap)
    assert out["extra_classes"] == ["lamp"] and out["episodes"] == 40 and 0 <= out["spl"] <= 1
    if policy == "learned":
        assert policy_net(module).class_vectors.shape[0] == len(Ontology.load("paper").classes)
    with pytest.raises(ConfigError, match="eval.allow_extra_classes"):
        evaluate(module, cfg, "train", 40, progress=False, map=smap, allow_extra_classes=False)


def test_the_oracle_scores_extra_classes_zero_explicitly():
    """landmark_probs: a class id beyond the spawn models' table is no spawn site (0), poses stay 0."""
    onto = Ontology.load("paper")
    smap = load_map(_with_lamp(), onto)
    lay = smap.to_layout()
    _, models = environment(0, WorldConfig(), onto)
    prob = landmark_probs(lay[K.NODE_CLASS], lay[K.POSE_MASK], models, onto.target_ids("seen"))
    lamp = smap.num_poses + smap.landmark_index("lamp-1")
    assert int(lay[K.NODE_CLASS][0, lamp]) == len(onto.classes) and prob[0, :, lamp].eq(0).all()


def test_cli_notes_extra_classes_and_refuses_them_on_request(tmp_path):
    path = tmp_path / "lamp.json"
    path.write_text(json.dumps(_with_lamp()))
    proc = run_evaluate_cli("policy=oracle", f"eval.map={path}", tmp_path=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "note:" in proc.stdout and "['lamp']" in proc.stdout and "never spawn sites" in proc.stdout
    proc = run_evaluate_cli("policy=oracle", f"eval.map={path}", "eval.allow_extra_classes=false", tmp_path=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "eval.allow_extra_classes" in proc.stderr


def test_landmarks_seen_from_no_pose_are_never_an_episodes_only_spawn_site():
    """The apartment's fridge and stove lose their visibility links: a target that only they could hold (milk,
    butter, ...) would be unsolvable. Every episode is solvable (the oracle finds every target) and SPL is a number."""
    unseen = {"fridge", "stove"}
    data = _apartment()
    ids = {lm["id"] for lm in data["landmarks"] if lm["class"] in unseen}
    data["visibility"] = [v for v in data["visibility"] if v["landmark"] not in ids]
    cfg = OmegaConf.load(PAPER_ENV)
    out = evaluate("oracle", cfg, "train", 300, seed=0, batch_size=300, progress=False, map=load_map(data, "paper"))
    assert out["success_rate"] == 1.0 and 0 < out["spl"] <= 1 and out["shortest_path_length"] < 100


def test_a_map_without_visibility_links_is_refused_with_a_clear_message(tmp_path):
    cfg = OmegaConf.load(PAPER_ENV)
    blind = load_map(_apartment(visibility=[]), "paper")
    with pytest.raises(KeysRLError, match="no visibility link.*'visibility' records"):
        evaluate("oracle", cfg, "train", 10, progress=False, map=blind)
    path = tmp_path / "blind.json"
    path.write_text(json.dumps(_apartment(visibility=[])))
    proc = run_evaluate_cli("policy=random", f"eval.map={path}", tmp_path=tmp_path)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "visibility" in proc.stderr


def test_evaluate_takes_threads(tmp_path):
    proc = run_evaluate_cli("policy=random", "compute.threads=1", tmp_path=tmp_path, episodes=10)
    assert proc.returncode == 0, proc.stderr
    assert json.loads((tmp_path / "metrics.json").read_text())["config"]["compute"]["threads"] == 1
