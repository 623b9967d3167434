"""SemanticMapEnv in TorchRL's ParallelEnv (2 worker processes) with a Collector and keys_rl's actor.

Each worker runs a batched SemanticMapEnv of its own seed (so the workers play different
episodes); the Collector steps both workers and hands back ``[workers, rows, steps]`` batches,
which any TorchRL loss takes (see examples/custom_loop_ppo.py for a training loop).

    python examples/parallel_env.py            # the paper's world
    python examples/parallel_env.py --tiny     # a tiny world (what tests/test_examples.py runs)

It prints the shape of each batch and the episodes that ended in it, and the targets each
worker's episodes began with (different seeds: different episodes).
"""

from __future__ import annotations

import argparse
from functools import partial

import torch
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv

from keys_rl import SemanticMapEnv
from keys_rl.conf import group_defaults
from keys_rl.nn import build_actor

TINY_WORLD = {"num_poses": 60, "landmarks_min": 8, "landmarks_max": 24, "max_visibility": 8, "edges_per_landmark": 8}
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}  # the paper's network (conf/model/gcn.yaml)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a 60-pose world instead of the paper's 1000 poses")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rows", type=int, default=8, help="parallel episodes inside each worker")
    parser.add_argument("--batches", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    world = {**group_defaults("env", "paper")["world"], **(TINY_WORLD if args.tiny else {})}
    torch.manual_seed(args.seed)

    # one factory per worker, each with its own env seed; partial(SemanticMapEnv, ...) pickles for the worker processes
    factories = [partial(SemanticMapEnv, batch_size=args.rows, env_id=0, world=world, seed=args.seed + k)
                 for k in range(args.workers)]
    env = ParallelEnv(args.workers, factories)
    actor = build_actor(MODEL, None, SemanticMapEnv(batch_size=1, world=world).ontology)
    steps = 10  # one episode budget per row and batch
    collector = Collector(env, actor, frames_per_batch=args.workers * args.rows * steps,
                          total_frames=args.workers * args.rows * steps * args.batches,
                          auto_register_policy_transforms=False)
    first_targets, ended, found = None, 0, 0
    for i, data in enumerate(collector):
        if first_targets is None:
            first_targets = data["target"][..., 0].tolist()  # [workers][rows]: each worker's first episodes
        done, reward = data["next", "done"].squeeze(-1), data["next", "reward"].squeeze(-1)
        ended, found = ended + int(done.sum()), found + int((reward > 0).sum())
        print(f"batch {i}: {tuple(data.shape)} (workers, rows, steps), {int(done.sum())} episodes ended")
    collector.shutdown()
    print(f"first targets per worker: {first_targets}")
    print(f"{ended} episodes ended, {found} found the target (an untrained actor)")
    return {"first_targets": first_targets, "episodes": ended, "successes": found, "batch_shape": tuple(data.shape)}


if __name__ == "__main__":
    main()
