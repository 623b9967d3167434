"""GAE over a collected batch with keys_rl's critic: deactivate_vmap=True (maps shared between rows) vs TorchRL's default vmap.

Usage: python benchmarks/gae_vmap.py   (1 thread; prints the seconds of 3 interleaved repeats and the advantages' difference)
"""
import time, torch
from torchrl.collectors import Collector
from torchrl.objectives.value import GAE
from keys_rl.envs import SemanticMapEnv
from keys_rl.nn import build_actor, build_critic
torch.manual_seed(0); torch.set_num_threads(1)
env = SemanticMapEnv(batch_size=64, env_id=0, seed=0)
actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, env.ontology)
critic = build_critic({"share_trunk": False, "hidden": 64}, actor)
col = Collector(env, actor, frames_per_batch=1280, total_frames=1280, auto_register_policy_transforms=False)
data = next(iter(col))
res = {}
for rep in range(3):
    for off in (True, False):
        g = GAE(gamma=0.5, lmbda=0.95, value_network=critic, average_gae=False, deactivate_vmap=off)
        d = data.clone(); t = time.perf_counter()
        with torch.no_grad(): g(d)
        res.setdefault(off, []).append(time.perf_counter() - t); res[("adv", off)] = d["advantage"]
print({k: [round(x, 3) for x in v] for k, v in res.items() if not isinstance(k, tuple)})
print("max |adv diff|", (res[("adv", True)] - res[("adv", False)]).abs().max().item())
