"""A custom PPO training loop on SemanticMapEnv with TorchRL's stock parts: what to copy into your own code.

Collector -> GAE -> ReplayBuffer (minibatches without replacement) -> ClipPPOLoss -> Adam, with
keys_rl's actor (the paper's GCN policy over the map's nodes) and critic (a value head on the
same GCN embedding). ``python -m keys_rl.train algo=ppo`` runs the same recipe with logging,
checkpoints and evaluation (keys_rl/algos/actor_critic.py).

    python examples/custom_loop_ppo.py            # the paper's world, env 0: ~1 min per 10 iterations
    python examples/custom_loop_ppo.py --tiny     # a tiny world: seconds (what tests/test_examples.py runs)
    python examples/custom_loop_ppo.py --tiny --workers 2   # on a ParallelEnv of 2 worker processes

It prints, per iteration, the success rate of the episodes that ended in the batch, and at the
end the success rate of the trained actor and of a uniformly random one on the same 200 episodes.
"""

from __future__ import annotations

import argparse
from functools import partial

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import ParallelEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from keys_rl import SemanticMapEnv
from keys_rl.conf import group_defaults
from keys_rl.envs import PartialResetActionMask
from keys_rl.evaluate import evaluate
from keys_rl.nn import build_actor, build_critic

TINY_WORLD = {"num_poses": 60, "landmarks_min": 8, "landmarks_max": 24, "max_visibility": 8, "edges_per_landmark": 8}
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}  # the paper's network (conf/model/gcn.yaml)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a 60-pose world instead of the paper's 1000 poses")
    parser.add_argument("--iterations", type=int, default=None, help="collections (default: 12 tiny, 30 paper)")
    parser.add_argument("--rows", type=int, default=32, help="parallel episodes (env batch size)")
    parser.add_argument("--workers", type=int, default=0,
                        help="> 0: a ParallelEnv of this many worker processes, each a batched env of --rows rows")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    iterations = args.iterations or (12 if args.tiny else 30)
    env_cfg = group_defaults("env", "paper")  # conf/env/paper.yaml: the paper's world, env id 0
    env_cfg.update(cache_dir=None, world={**env_cfg["world"], **(TINY_WORLD if args.tiny else {})})
    torch.manual_seed(args.seed)

    make = partial(SemanticMapEnv, batch_size=args.rows, env_id=env_cfg["id"], world=env_cfg["world"])
    if args.workers:  # workers of one factory: set_seed gives each its own seed (PartialResetActionMask warns if not)
        env = TransformedEnv(ParallelEnv(args.workers, make), PartialResetActionMask())
        env.set_seed(args.seed)
    else:
        env = make(seed=args.seed)
    actor = build_actor(MODEL, None, SemanticMapEnv(world=env_cfg["world"]).ontology)  # samples under action_mask
    critic = build_critic({"share_trunk": False, "hidden": 64}, actor)  # writes "state_value" [B, 1]

    frames = args.rows * max(args.workers, 1) * 20  # 20 steps per row and collection (episodes continue across)
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames * iterations,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames), sampler=SamplerWithoutReplacement(),
                          batch_size=frames // 4)
    # deactivate_vmap: GAE's default vmap works too (the GCN falls back to its reference form there), but the
    # plain call lets the critic share one GCN pass between rows holding the same map (docs/algorithms.md)
    gae = GAE(gamma=0.5, lmbda=0.95, value_network=critic, average_gae=False, deactivate_vmap=True)
    loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=0.2, entropy_coeff=0.01, normalize_advantage=True)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=1e-3)

    for i, data in enumerate(collector):
        ended = data["next", "done"].squeeze(-1)
        found = data["next", "reward"].squeeze(-1) > 0  # the reward is 1 at the goal that finds the target
        for _ in range(4):  # epochs
            with torch.no_grad():
                gae(data)  # writes "advantage" and "value_target"
            buffer.empty()
            buffer.extend(data.reshape(-1))
            for batch in buffer:  # minibatches without replacement, one pass
                out = loss_fn(batch)
                loss = out["loss_objective"] + out["loss_critic"] + out["loss_entropy"]
                optim.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), 1.0)
                optim.step()
        print(f"iteration {i}: {int(ended.sum())} episodes ended, success {found.sum().item() / max(int(ended.sum()), 1):.2f}")
    collector.shutdown()

    # keys_rl's evaluation protocol (keys_rl.evaluate): both policies on the same 200 episodes of env 0
    with set_exploration_type(ExplorationType.RANDOM):
        learned = evaluate(actor, env_cfg, "train", 200, seed=1, batch_size=200, progress=False)
    random = evaluate("random", env_cfg, "train", 200, seed=1, batch_size=200, progress=False)
    print(f"success on 200 episodes: learned {learned['success_rate']:.2f}, random {random['success_rate']:.2f}")
    return {"learned": learned, "random": random}


if __name__ == "__main__":
    main()
