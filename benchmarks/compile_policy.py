"""torch.compile on the policy network: compile time, steady-state forward time and graph breaks, against eager.

Usage: python benchmarks/compile_policy.py [--calls 20] [--rows 64] [--wave]   (1 thread; the paper's world, env 0)

For the fast network (FastGCNPolicyNet, the training default) and the reference one (GCNPolicyNet), on one
batch of ``rows`` observations of env 0 (the logits of one step, no gradients): the eager seconds per call,
the first compiled call (compilation included), the compiled seconds per call after it, and the graph breaks
``torch._dynamo.explain`` counts. Ratios are against eager in the same run.
"""

from __future__ import annotations

import argparse
import time

import torch

from keys_rl import SemanticMapEnv
from keys_rl.nn import POLICY_IN_KEYS, FastGCNPolicyNet, GCNPolicyNet
from keys_rl.world import class_vectors


def per_call(fn, args, calls: int) -> float:
    start = time.perf_counter()
    for _ in range(calls):
        fn(*args)
    return (time.perf_counter() - start) / calls


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--rows", type=int, default=64)
    parser.add_argument("--wave", action="store_true", help="also time the steps of a wave (inputs that change)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env = SemanticMapEnv(batch_size=args.rows, env_id=0, seed=0)
    td = env.reset()
    inputs = tuple(td.get(k) for k in POLICY_IN_KEYS)
    vectors = class_vectors(list(env.ontology.classes))
    for cls in (FastGCNPolicyNet, GCNPolicyNet):
        torch.manual_seed(0)
        net = cls(vectors).eval()
        with torch.no_grad():
            eager = per_call(net, inputs, args.calls)
            explained = torch._dynamo.explain(net)(*inputs)
            torch._dynamo.reset()
            compiled = torch.compile(net)
            start = time.perf_counter()
            out = compiled(*inputs)
            first = time.perf_counter() - start
            steady = per_call(compiled, inputs, args.calls)
            same = torch.allclose(out, net(*inputs), atol=1e-5)
        print(f"{cls.__name__}: eager {eager * 1e3:.1f} ms/call; compiled: first call {first:.1f} s, then "
              f"{steady * 1e3:.1f} ms/call ({eager / steady:.2f}x eager); {explained.graph_break_count} graph breaks, "
              f"{explained.graph_count} graphs; same logits {same}", flush=True)
        if args.wave and cls is FastGCNPolicyNet:
            wave_times(net, compiled, env, args.rows)
        torch._dynamo.reset()


def wave_times(net, compiled, env, rows: int) -> None:
    """The seconds of a wave's steps (masks shrink, rows end: other inputs each step), eager and compiled."""
    steps = env.rollout(env.budget, lambda td: td.set("action", env.action_spec.rand()), break_when_all_done=True)
    inputs = [tuple(steps[:, t].get(k) for k in POLICY_IN_KEYS) for t in range(steps.shape[1])]
    for name, fn in (("eager", net), ("compiled", compiled), ("compiled again", compiled)):
        start = time.perf_counter()
        with torch.no_grad():
            for x in inputs:
                fn(*x)
        print(f"  a wave of {len(inputs)} steps ({rows} rows), {name}: {time.perf_counter() - start:.2f} s", flush=True)


if __name__ == "__main__":
    main()
