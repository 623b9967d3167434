"""Offline training from a dumped replay buffer of compact frames: collect, dump (with the map bank), load, train.

A random policy (TorchRL's ``RandomPolicy`` on the env's action spec, drawing allowed nodes from the env's
generator) fills a replay buffer with compact frames (a ``map_id`` per frame instead of the map); the buffer is
dumped to a folder with ``ReplayBuffer.dumps`` and its map bank beside it (``MapBank.dump``); a fresh process
would load both (``ReplayBuffer.loads``, ``MapBank.load``) and train a DQN on the stored transitions only.

    python examples/offline_replay.py --tiny           # a 60-pose world (what tests/test_examples.py runs)
    python examples/offline_replay.py --folder buf/    # keep the dumped buffer in buf/
"""

from __future__ import annotations

import argparse
import tempfile

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, SoftUpdate

from keys_rl import SemanticMapEnv
from keys_rl.algos import q_network
from keys_rl.conf import group_defaults
from keys_rl.envs import MapBank
from keys_rl.evaluate import evaluate_policy
from keys_rl.world import class_vectors

TINY_WORLD = {"num_poses": 60, "landmarks_min": 8, "landmarks_max": 24, "max_visibility": 8, "edges_per_landmark": 8}
MODEL = {"gcn_channels": [64], "mlp_channels": [64, 32]}  # the paper's network (conf/model/gcn.yaml)


def collect_and_dump(env: SemanticMapEnv, frames: int, folder) -> None:
    """Random-policy frames of ``env`` (compact) dumped into ``folder`` with the env's map bank."""
    buffer = ReplayBuffer(storage=LazyTensorStorage(frames))
    for data in Collector(env, None, frames_per_batch=env.batch_size[0] * 10, total_frames=frames,
                          auto_register_policy_transforms=False):
        buffer.extend(data.reshape(-1))  # Collector(env, None): RandomPolicy(env.action_spec), allowed nodes only
    buffer.dumps(folder)
    MapBank(env.map_bank).dump(folder)  # without it the frames' map_id point nowhere


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a 60-pose world instead of the paper's 1000 poses")
    parser.add_argument("--frames", type=int, default=4_000, help="frames collected by the random policy")
    parser.add_argument("--updates", type=int, default=300, help="offline DQN updates")
    parser.add_argument("--folder", default=None, help="where to dump the buffer (default: a temporary folder)")
    parser.add_argument("--eval-episodes", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    world = {**group_defaults("env", "paper")["world"], **(TINY_WORLD if args.tiny else {})}
    env = SemanticMapEnv(batch_size=32, env_id=0, world=world, seed=args.seed, compact=True)

    with tempfile.TemporaryDirectory() as tmp:
        folder = args.folder or tmp
        collect_and_dump(env, args.frames, folder)
        # --- what another process does: load the frames and their bank
        buffer = ReplayBuffer(storage=LazyTensorStorage(args.frames))
        buffer.loads(folder)
        bank = MapBank.load(folder)

    vectors = class_vectors(list(env.ontology.classes))
    qvalue = QValueActor(TensorDictSequential(bank, q_network(MODEL, vectors)), spec=env.action_spec_unbatched,
                         action_mask_key="action_mask")
    loss_fn = DQNLoss(qvalue, action_space=env.action_spec, delay_value=True)
    loss_fn.make_value_estimator(gamma=0.5, deactivate_vmap=True)
    target_update, optim = SoftUpdate(loss_fn, eps=0.99), torch.optim.Adam(loss_fn.parameters(), lr=1e-3)
    for step in range(args.updates):
        loss = loss_fn(buffer.sample(256))["loss"]
        optim.zero_grad()
        loss.backward()
        optim.step()
        target_update.step()
        if step % 100 == 0:
            print(f"update {step}: loss {loss.item():.4f}")

    kw = {"world": TINY_WORLD if args.tiny else None, "episodes": args.eval_episodes, "seed": 1}
    learned = evaluate_policy(qvalue, name="offline_dqn", **kw)
    random = evaluate_policy("random", **kw)
    print(f"{len(buffer)} frames loaded; success on {args.eval_episodes} episodes: offline DQN "
          f"{learned['success_rate']:.3f} ({learned['steps_to_target']:.2f} steps), random {random['success_rate']:.3f}")
    return {"learned": learned, "random": random, "frames": len(buffer)}


if __name__ == "__main__":
    main()
