"""Random-policy env throughput: TorchRL's ``env.rand_action`` through the env's ``NodeActionSpec`` against the
draws it replaces, in one process, interleaved.

    python benchmarks/rand_action.py                 # 1000 rows, env 0, 5 repeats, 1 thread
    python benchmarks/rand_action.py --rows 64 --repeats 9

Each repeat plays ``--waves`` waves of full episodes (reset, then ``budget`` steps) of env 0 with random actions
drawn three ways, in turn (a, b, c, a, b, c, ...):

  spec        ``env.rand_action(td)`` (TorchRL's own, the env's ``NodeActionSpec.rand``: ``uniform_choice`` with the
              env's generator)
  direct      ``td.set("action", uniform_choice(td["action_mask"]))`` (what the env's ``rand_action`` override
              did before the masked spec; no TorchRL plumbing)
  multinomial TorchRL's ``Categorical.rand`` with the same mask (``torch.multinomial`` over ``[B, N]``)

Printed: env steps/s (median) and the median of the per-repeat ratios to ``direct``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torchrl.data import Categorical

from keys_rl import SemanticMapEnv
from keys_rl.masks import uniform_choice


def run(env: SemanticMapEnv, draw, waves: int) -> float:
    """Env steps/s of ``waves`` waves of random episodes, actions from ``draw(td)``."""
    steps, t0 = 0, time.perf_counter()
    for _ in range(waves):
        td = env.reset()
        for _t in range(env.budget):
            td = env.step(draw(td))["next"]
            steps += env.batch_size[0]
    return steps / (time.perf_counter() - t0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, default=1000)
    ap.add_argument("--waves", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    env = SemanticMapEnv(batch_size=args.rows, env_id=0, seed=0, validate_actions=False)
    plain = Categorical(env.action_spec.n, shape=env.action_spec.shape)

    def multinomial(td):
        plain.update_mask(td["action_mask"])
        return td.set("action", plain.rand())

    ways = {"spec": env.rand_action, "direct": lambda td: td.set("action", uniform_choice(td["action_mask"])),
            "multinomial": multinomial}
    res = {name: [] for name in ways}
    run(env, env.rand_action, 1)  # warm-up
    for _ in range(args.repeats):
        for name, draw in ways.items():
            res[name].append(run(env, draw, args.waves))
    print(f"rows={args.rows} waves={args.waves} repeats={args.repeats} threads={args.threads}")
    for name, v in res.items():
        ratio = statistics.median(a / b for a, b in zip(v, res["direct"]))
        print(f"{name:12s} {statistics.median(v):10.0f} steps/s   ratio to direct {ratio:.3f}")


if __name__ == "__main__":
    main()
