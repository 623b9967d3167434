import os
import subprocess
import sys
import warnings
from pathlib import Path

import pytest
import torch

from keys_rl.world import Ontology, class_vectors

warnings.filterwarnings("ignore", category=DeprecationWarning)

#: a small world for fast tests (same generator, smaller sizes)
TINY_WORLD = dict(num_poses=60, landmarks_min=8, landmarks_max=24, max_visibility=8, edges_per_landmark=8)


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(1)
    yield


@pytest.fixture
def tiny_world():
    return dict(TINY_WORLD)


@pytest.fixture(scope="session")
def vectors():
    """``[C, d]`` bundled word vectors of the paper ontology's classes (the policy's class table)."""
    return class_vectors(list(Ontology.load("paper").classes))


def run_evaluate_cli(*overrides, tmp_path, episodes=40):
    """``python -m keys_rl.evaluate`` on a small world, run dir ``tmp_path``; returns the CompletedProcess."""
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    tiny = ["env.world.num_poses=50", "env.world.landmarks_min=5", "env.world.landmarks_max=20",
            f"eval.episodes={episodes}", "eval.progress=false", f"hydra.run.dir={tmp_path}"]
    return subprocess.run([sys.executable, "-m", "keys_rl.evaluate", *tiny, *overrides], cwd=root, env=env,
                          capture_output=True, text=True, timeout=180)
