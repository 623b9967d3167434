"""Where an update's time goes: the parts of the real ``keys_rl.train.train(cfg)`` loop, timed.

Run by hand (the machine must be otherwise idle):

    python benchmarks/update_breakdown.py                        # 12,800 episodes, 2 threads
    python benchmarks/update_breakdown.py --episodes 3200 --threads 1
    python benchmarks/update_breakdown.py --agents 10             # a stack of 10 agents (agents=10)
    python benchmarks/update_breakdown.py --threads 1 compute=fast   # with config overrides
    python benchmarks/update_breakdown.py --fill-uninitialized   # with PyTorch's NaN fill of new tensors
    python benchmarks/update_breakdown.py --no-map-cache         # the fast net without its map cache

Wraps the methods that make up an update (the rollout, the policy's calls and its sampler,
the network's forward pass, the env's ``step``/``_step``/``reset``/``step_mdp``, the rollout's
recording of each step and its restacking, the loss, the backward pass, Adam) with
wall-clock timers, trains with the default config (no final evaluation) and prints
milliseconds per update and calls per update. Parts nest (the policy's calls hold the
network and the sampler; the rollout holds the policy, the env, the recording and the
restacking), so the column does not add up to the total. A nested call of the same method
(the network calls itself once per distinct map and target) is counted once, from its
outermost call.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def timed_parts():
    """The ``(owner, method name, label)`` triples that are timed."""
    from torchrl.envs import EnvBase

    import keys_rl.envs.semantic_map as E
    from keys_rl.nn import EpisodeParamsCache, FastGCNPolicyNet
    import keys_rl.objectives.reinforce as O
    import keys_rl.envs.rollout as R

    return [(R, "rollout_episodes", "rollout"), (EpisodeParamsCache, "forward", "policy calls"),
            (EpisodeParamsCache, "_sample", "  sampler"), (FastGCNPolicyNet, "forward", "  network forward"),
            (EnvBase, "step", "env.step"), (E.SemanticMapEnv, "_step", "  env._step"),
            (EnvBase, "reset", "env.reset"), (EnvBase, "step_mdp", "env.step_mdp"), (R._Steps, "record", "recording"),
            (R._Steps, "rollout", "restacking"), (O.ReinforceLoss, "forward", "loss forward"),
            (torch.Tensor, "backward", "backward"), (torch.optim.Adam, "step", "Adam")]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=12800)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--agents", type=int, default=1, help="train a stack of this many agents (agents=K)")
    ap.add_argument("--no-map-cache", action="store_true",
                    help="every FastGCNPolicyNet with cache_maps = False: recompute the map-only work at every call")
    ap.add_argument("--fill-uninitialized", action="store_true",
                    help="keep PyTorch's NaN fill of new tensors (keys_rl.compute.process.FILL_UNINITIALIZED_MEMORY=True)")
    ap.add_argument("overrides", nargs="*", help="more config overrides, e.g. compute=fast")
    args = ap.parse_args()
    import keys_rl.compute.process as R
    import keys_rl.train.loop as T

    R.FILL_UNINITIALIZED_MEMORY = args.fill_uninitialized
    from keys_rl.nn import FastGCNPolicyNet

    init = FastGCNPolicyNet.__init__

    def init_with_cache_setting(self, *a, **k):
        init(self, *a, **k)
        self.cache_maps = not args.no_map_cache

    FastGCNPolicyNet.__init__ = init_with_cache_setting
    from throughput import compose

    total, calls = collections.defaultdict(float), collections.Counter()
    depth = collections.Counter()
    originals = []

    def wrap(owner, name, label):
        f = getattr(owner, name)
        originals.append((owner, name, f))

        def timed(*a, **k):
            depth[label] += 1
            t0 = time.perf_counter()
            try:
                return f(*a, **k)
            finally:
                depth[label] -= 1
                if not depth[label]:  # the outermost call only
                    total[label] += time.perf_counter() - t0
                    calls[label] += 1

        setattr(owner, name, timed)

    for owner, name, label in timed_parts():
        wrap(owner, name, label)
    rollout = T.rollout_episodes
    T.rollout_episodes = sys.modules["keys_rl.envs.rollout"].rollout_episodes  # train's own reference, timed
    try:
        with tempfile.TemporaryDirectory() as tmp:
            cfg = compose([f"train.episodes={args.episodes}", f"run_dir={tmp}", f"compute.threads={args.threads}",
                           "eval.env_sets=[]", "eval.baselines=[]", "log.plot=false", "log.logger=none",
                           "train.progress=false", "train.snapshot_every=0", f"agents={args.agents}", *args.overrides])
            m = T.train(cfg)
    finally:
        T.rollout_episodes = rollout
        for owner, name, f in originals:
            setattr(owner, name, f)
    t, updates = (m["training"] if args.agents == 1 else m["agents"][0]["training"]), calls["rollout"]
    print(f"{t['episodes']} episodes, {updates} updates, {calls['  env._step'] / updates:.1f} env steps per update, "
          f"{t.get('stack_episodes_per_second', t['episodes_per_second']):.0f} episodes/s, {t['seconds'] / updates * 1e3:.1f} ms per update")
    print(f"{'part':<20}{'ms/update':>10}{'calls/update':>14}")
    for _, _, label in timed_parts():
        print(f"{label:<20}{total[label] / updates * 1e3:>10.2f}{calls[label] / updates:>14.1f}")


if __name__ == "__main__":
    main()
