"""A DQN loop on SemanticMapEnv with TorchRL's stock parts: the env's spec in QValueActor, EGreedyModule and DQNLoss.

Collector (epsilon-greedy over the allowed nodes) -> ReplayBuffer of compact frames (a ``map_id`` per frame,
``MapBank`` puts the maps back) -> DQNLoss (TD(0) targets from a soft-updated target network) -> Adam. The
Q-network is the paper's GCN (``keys_rl.algos.q_network``: its per-node scores read as Q-values).

    python examples/custom_loop_dqn.py --tiny          # a 60-pose world: seconds (what tests/test_examples.py runs)
    python examples/custom_loop_dqn.py --seconds 150   # the paper's world, env 0, 150 s (docs/algorithms.md)

It prints the success rate of the episodes that ended per batch, and at the end the greedy policy's and a
random policy's success on the same seeded evaluation episodes (``keys_rl.evaluate.evaluate_policy``).
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.modules import EGreedyModule, QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate

from keys_rl import SemanticMapEnv
from keys_rl.algos import q_network
from keys_rl.conf import group_defaults
from keys_rl.envs import MapBank
from keys_rl.evaluate import evaluate_policy
from keys_rl.world import class_vectors

TINY_WORLD = {"num_poses": 60, "landmarks_min": 8, "landmarks_max": 24, "max_visibility": 8, "edges_per_landmark": 8}
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}  # the paper's network (conf/model/gcn.yaml)


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a 60-pose world instead of the paper's 1000 poses")
    parser.add_argument("--iterations", type=int, default=None, help="collections (default: 40 tiny, no limit paper)")
    parser.add_argument("--seconds", type=float, default=None, help="stop after this much training time")
    parser.add_argument("--rows", type=int, default=32, help="parallel episodes (env batch size)")
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--eval-seed", type=int, default=1)
    parser.add_argument("--eval-sets", default="train", help="comma-separated: train,unseen_env,unseen_classes")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (small updates: 1 is fastest)")
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    iterations = args.iterations or (40 if args.tiny or args.seconds is None else 10**9)
    world = {**group_defaults("env", "paper")["world"], **(TINY_WORLD if args.tiny else {})}
    torch.manual_seed(args.seed)

    # compact frames: the buffer holds a map_id per frame, MapBank (inside the Q-network) reads the maps back
    env = SemanticMapEnv(batch_size=args.rows, env_id=0, world=world, seed=args.seed, compact=True)
    q = TensorDictSequential(MapBank(env.map_bank), q_network(MODEL, class_vectors(list(env.ontology.classes))))
    qvalue = QValueActor(q, spec=env.action_spec_unbatched, action_mask_key="action_mask")  # greedy, allowed nodes
    frames = args.rows * 5
    explore = EGreedyModule(env.action_spec, eps_init=1.0, eps_end=0.05, annealing_num_steps=frames * 50,
                            action_mask_key="action_mask")  # random allowed nodes from the env's generator
    policy = TensorDictSequential(qvalue, explore, selected_out_keys=["action"])  # no maps in the frames
    collector = Collector(env, policy, frames_per_batch=frames, total_frames=frames * iterations,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(20_000), batch_size=256)
    loss_fn = DQNLoss(qvalue, action_space=env.action_spec, delay_value=True)  # the env's spec, as a Categorical
    # gamma: the discount of keys_rl's REINFORCE; deactivate_vmap: under vmap the GCN takes its slow form
    loss_fn.make_value_estimator(gamma=0.5, deactivate_vmap=True)
    target_update = SoftUpdate(loss_fn, eps=0.99)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=1e-3)

    episodes, start, frames_seen = 0, time.perf_counter(), 0
    for i, data in enumerate(collector):
        buffer.extend(data.reshape(-1))
        frames_seen += data.numel()
        explore.step(data.numel())
        ended = data["next", "done"].sum().item()
        episodes += ended
        found = (data["next", "reward"] > 0).sum().item()
        if len(buffer) >= 1_000:
            for _ in range(4):  # updates per collection
                loss = loss_fn(buffer.sample())["loss"]
                optim.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), 1.0)
                optim.step()
                target_update.step()
        if i % 10 == 0:
            eps = explore.eps.item()
            print(f"batch {i}: {ended} episodes ended, success {found / max(ended, 1):.2f}, eps {eps:.2f}")
        if args.seconds is not None and time.perf_counter() - start > args.seconds:
            break
    collector.shutdown()
    seconds = time.perf_counter() - start

    # keys_rl's evaluation protocol: the greedy Q-policy and a random one on the same seeded episodes of each set
    world_kw = {"world": TINY_WORLD if args.tiny else None, "episodes": args.eval_episodes, "seed": args.eval_seed}
    learned, random = {}, {}
    for env_set in args.eval_sets.split(","):
        learned[env_set] = evaluate_policy(qvalue, env_set, name="dqn", **world_kw)
        random[env_set] = evaluate_policy("random", env_set, **world_kw)
        print(f"{env_set}: success on {args.eval_episodes} episodes: learned {learned[env_set]['success_rate']:.3f} "
              f"({learned[env_set]['steps_to_target']:.2f} steps), random {random[env_set]['success_rate']:.3f}")
    print(f"{frames_seen} frames, {episodes} episodes in {seconds:.0f} s")
    return {"learned": learned, "random": random, "frames": frames_seen, "episodes": episodes, "seconds": seconds}


if __name__ == "__main__":
    main()
