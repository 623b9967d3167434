"""Evaluation on SLAM-sized maps: a trajectory of thousands of poses with loop closures, path metrics on.

:func:`keys_rl.world.maps.synthetic.slam_map` builds the map the way an object-based SLAM
system would report a robot's exploration of a house (a metric trajectory through rooms,
loop closures, furniture); the tests use the same maps (``tests/test_path_length.py``).

Run::

    PYTHONPATH=. python benchmarks/large_maps.py                      # 5,000 poses, 51 loop closures
    PYTHONPATH=. python benchmarks/large_maps.py --poses 2000 --episodes 200

It prints, per map size and policy, the wall time of ``keys_rl.evaluate.evaluate`` with
``path=True`` (map loading, the env's distance structures, the episodes and the metrics)
and, as the reference in the same run, the time of the plain Dijkstra of
:func:`keys_rl.envs.pose_distances` for every move the episodes made (the work a
per-move search would do).
"""

from __future__ import annotations

import argparse
import random
import time

import torch
from omegaconf import OmegaConf

from keys_rl.conf import CONF_DIR
from keys_rl.envs import pose_distances
from keys_rl.evaluate import evaluate
from keys_rl.world import load_map
from keys_rl.world.maps.synthetic import slam_map


def _time_evaluate(smap, policy: str, episodes: int, seed: int) -> tuple[float, dict]:
    env_cfg = OmegaConf.load(CONF_DIR / "env" / "paper.yaml")
    t = time.perf_counter()
    m = evaluate(policy, env_cfg, "train", episodes, seed=seed, batch_size=min(1000, episodes), progress=False,
                 path=True, map=smap)
    return time.perf_counter() - t, m


def _time_reference(smap, moves: int, seed: int) -> float:
    """Seconds per move of a plain Dijkstra from the move's start pose (pose_distances), timed on ``moves`` moves."""
    rng = random.Random(seed)
    t = time.perf_counter()
    for _ in range(moves):
        pose_distances(smap, rng.randrange(smap.num_poses))
    return (time.perf_counter() - t) / moves


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--poses", type=int, nargs="+", default=[1000, 5000])
    parser.add_argument("--loops", type=int, default=51)
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--policies", nargs="+", default=["oracle", "random"])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f"{'poses':>6} {'policy':>8} {'evaluate s':>11} {'moves':>7} {'reference s':>12} {'ratio':>7} "
          f"{'success':>8} {'SPL':>6}")
    for P in args.poses:
        t = time.perf_counter()
        smap = load_map(slam_map(P, args.loops, seed=0), "paper")
        load_s = time.perf_counter() - t
        per_move = _time_reference(smap, 20, seed=1)
        for policy in args.policies:
            seconds, m = _time_evaluate(smap, policy, args.episodes, seed=0)
            moves = round(m["episodes"] * (m["success_rate"] * m["steps_to_target"] + (1 - m["success_rate"]) * 10))
            ref = per_move * moves
            print(f"{P:>6} {policy:>8} {seconds:>11.2f} {moves:>7} {ref:>12.1f} {ref / seconds:>6.1f}x "
                  f"{m['success_rate']:>8.3f} {m['spl']:>6.3f}")
        print(f"{P:>6} (loading and validating the map file's object: {load_s:.2f} s)")


if __name__ == "__main__":
    main()
