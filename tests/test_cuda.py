"""device=cuda: env, policy, loss and a K-agent stack on the GPU (skipped without one)."""

import pytest
import torch
from test_train import tiny_cfg

from keys_rl import SemanticMapEnv
from keys_rl.train import train

pytestmark = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")


def test_env_state_and_observations_live_on_the_gpu(tiny_world):
    env = SemanticMapEnv(batch_size=4, seed=0, world=tiny_world, device="cuda")
    td = env.rollout(env.budget, break_when_all_done=True)
    assert all(v.device.type == "cuda" for v in td.values(True, True))


@pytest.mark.parametrize("agents", [1, 2])
def test_training_on_the_gpu_learns_like_on_the_cpu(tmp_path, agents):
    extra = ["train.episodes=1536", f"agents={agents}", "eval.baselines=[]"]
    gpu = train(tiny_cfg(tmp_path / "gpu", "compute.device=cuda", *extra))
    cpu = train(tiny_cfg(tmp_path / "cpu", *extra))
    runs = zip(gpu.get("agents", [gpu]), cpu.get("agents", [cpu]))
    for g, c in runs:  # different kernels, so different numbers; the same quality within sampling noise
        assert g["train"]["success_rate"] > 0.6
        assert abs(g["train"]["success_rate"] - c["train"]["success_rate"]) < 0.15
