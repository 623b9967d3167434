"""A discrete-SAC loop on SemanticMapEnv with TorchRL's stock DiscreteSACLoss: finite masking, a reachable target.

Collector (the actor samples allowed nodes) -> ReplayBuffer of compact frames -> DiscreteSACLoss (two Q-networks,
soft-updated targets, learned temperature) -> Adam. Two things keys_rl provides for it: the actor's masked-out
nodes get a finite log-probability (``make_actor(net, neg_inf=FINITE_NEG_INF)``; with ``-inf`` the loss's
``prob * log_prob`` is NaN), and the target entropy is one the masked policy can reach
(``keys_rl.algos.reachable_entropy``; TorchRL's ``"auto"`` counts every node slot, so the temperature would grow
without bound).

    python examples/custom_loop_sac.py --tiny          # a 60-pose world: seconds (what tests/test_examples.py runs)
    python examples/custom_loop_sac.py --seconds 150   # the paper's world, env 0, 150 s (docs/algorithms.md)
"""

from __future__ import annotations

import argparse
import time

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.objectives import DiscreteSACLoss, SoftUpdate

from keys_rl import SemanticMapEnv
from keys_rl.algos import q_network, reachable_entropy
from keys_rl.conf import group_defaults
from keys_rl.envs import MapBank
from keys_rl.nn import FINITE_NEG_INF, build_net, make_actor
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
    parser.add_argument("--entropy-weight", type=float, default=0.3, help="target entropy: this share of the largest")
    parser.add_argument("--alpha", type=float, default=0.05, help="initial temperature (rewards are 0 or 1)")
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

    env = SemanticMapEnv(batch_size=args.rows, env_id=0, world=world, seed=args.seed, compact=True)
    vectors = class_vectors(list(env.ontology.classes))
    actor = make_actor(build_net(MODEL, vectors), neg_inf=FINITE_NEG_INF, map_bank=env.map_bank)
    qvalue = TensorDictSequential(MapBank(env.map_bank), q_network(MODEL, vectors))
    frames = args.rows * 5
    collector = Collector(env, actor, frames_per_batch=frames, total_frames=frames * iterations,
                          auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(20_000), batch_size=256)
    target = reachable_entropy(env, args.entropy_weight)
    loss_fn = DiscreteSACLoss(actor, qvalue, action_space=env.action_spec, num_actions=env.action_spec.n,
                              target_entropy=target, alpha_init=args.alpha,
                              deactivate_vmap=True)  # under vmap the GCN takes its slow form (docs/algorithms.md)
    loss_fn.make_value_estimator(gamma=0.5)  # the discount of keys_rl's REINFORCE (deactivate_vmap: the loss's)
    target_update = SoftUpdate(loss_fn, eps=0.99)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=1e-3)

    episodes, start, frames_seen, last = 0, time.perf_counter(), 0, {}
    for i, data in enumerate(collector):
        buffer.extend(data.exclude("logits", "action_log_prob").reshape(-1))  # the frames without the actor's outputs
        frames_seen += data.numel()
        ended = data["next", "done"].sum().item()
        episodes += ended
        found = (data["next", "reward"] > 0).sum().item()
        if len(buffer) >= 1_000:
            for _ in range(4):
                out = loss_fn(buffer.sample())
                loss = out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]
                optim.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(loss_fn.parameters(), 1.0)
                optim.step()
                target_update.step()
            last = {k: out[k].item() for k in ("loss_actor", "loss_qvalue", "alpha", "entropy")}
        if i % 10 == 0:
            print(f"batch {i}: {ended} episodes ended, success {found / max(ended, 1):.2f}, "
                  + ", ".join(f"{k} {v:.3g}" for k, v in last.items()))
        if args.seconds is not None and time.perf_counter() - start > args.seconds:
            break
    collector.shutdown()
    seconds = time.perf_counter() - start

    # keys_rl's evaluation protocol: the learned and a random policy on the same seeded episodes of each set
    world_kw = {"world": TINY_WORLD if args.tiny else None, "episodes": args.eval_episodes, "seed": args.eval_seed}
    learned, random = {}, {}
    for env_set in args.eval_sets.split(","):
        learned[env_set] = evaluate_policy(actor, env_set, name="sac", **world_kw)
        random[env_set] = evaluate_policy("random", env_set, **world_kw)
        print(f"{env_set}: success on {args.eval_episodes} episodes: learned {learned[env_set]['success_rate']:.3f} "
              f"({learned[env_set]['steps_to_target']:.2f} steps), random {random[env_set]['success_rate']:.3f}")
    print(f"{frames_seen} frames, {episodes} episodes in {seconds:.0f} s")
    return {"learned": learned, "random": random, "frames": frames_seen, "episodes": episodes, "seconds": seconds,
            "losses": last, "target_entropy": target}


if __name__ == "__main__":
    main()
