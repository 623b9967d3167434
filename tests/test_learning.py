"""Learning checks: the default recipe learns the paper's task (slow: run with ``python -m pytest -m slow``)."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from keys_rl.train import train

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_default_recipe_learns_env0_close_to_the_oracle(tmp_path):
    """20,000 episodes of the default config on env 0: near-perfect success on the training environment, steps
    within 1.5x of the exact oracle's on the same episodes, and far better than random on unseen environments."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("config", overrides=["compute.threads=1", "train.episodes=20000", f"run_dir={tmp_path}",
                                           "train.progress=false", "eval.episodes=500", "log.plot=false",
                                           "eval.baselines=[random,oracle]"])
    m = train(cfg)
    learned, oracle, random = m["train"], m["baselines"]["oracle"]["train"], m["baselines"]["random"]["train"]
    assert learned["success_rate"] >= 0.95, learned
    assert learned["steps_to_target"] <= 1.5 * oracle["steps_to_target"], (learned, oracle)
    unseen, unseen_random = m["unseen_env"], m["baselines"]["random"]["unseen_env"]
    assert unseen["success_rate"] >= unseen_random["success_rate"] + 0.3, (unseen, unseen_random)
    assert random["success_rate"] < 0.6
