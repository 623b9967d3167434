"""Throughput benchmark: env, training and evaluation, framework vs. a bare PyTorch loop.

Run by hand (not part of the tests; the machine must be otherwise idle for stable numbers):

    python benchmarks/throughput.py                    # all parts, 3 repeats, 1 thread
    python benchmarks/throughput.py --parts env eval --repeats 5 --threads 2
    python benchmarks/throughput.py --json out.json

Every part runs on the same maps and seeds in one process; each figure is the median of
``--repeats`` runs. The two sides of a ratio (framework and bare loop, one agent and the
stack) run in turn, a, b, a, b, ..., and the ratio is the median of the per-repeat ratios,
so a slow drift of a shared machine hits both sides alike. Printed: a table and, with
``--json``, the raw numbers.

Parts:
  env     random policy through ``SemanticMapEnv`` (waves of full resets): env steps/s and
          episodes/s, fixed layout (env 0) and fresh layouts (incl. map generation)
  train   the real ``keys_rl.train.train(cfg)`` path (default config, no final evaluation)
          and ``benchmarks/bare_reinforce.py`` (same math, no TorchRL/TensorDict): episodes/s
          and the ratio framework / bare (time per episode); the bare loop gets the default
          config's batch size, learning rate and schedule, discount, env id and seed
  eval    ``keys_rl.evaluate.evaluate`` for random, oracle and an (untrained) learned policy
  memory  peak resident memory of a default training run with its final evaluation (its own
          subprocess; ``/proc/self/status``'s VmHWM, see :func:`peak_rss_mib`)
  floor   TorchRL's own cost of a training rollout (``keys_rl.envs.rollout.rollout_episodes``:
          ``env.reset``, ``env.step``, ``env.step_mdp``, recording and restacking, 10 steps of
          64 rows) with an env whose ``_reset`` / ``_step`` hand back fixed TensorDicts of the
          real env's entries and a policy that writes a fixed action: ms per rollout, against
          the real env with the same fixed-action policy (the env's own logic added)
  agents  ``train(cfg)`` with ``agents=K`` (``--agents``, default 10: seeds 0..K-1 on env 0)
          against one agent: episodes/s of all agents together, and the ratio to K
          sequential single runs (= stack episodes/s / single-run episodes/s)
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))




def median_of(fn, repeats):
    """Every measure of ``fn()``, median over ``repeats`` runs."""
    return interleaved({"runs": fn}, repeats)["runs"]


def bench_env(batch: int, episodes: int, fresh: bool) -> dict:
    from keys_rl import SemanticMapEnv

    env = SemanticMapEnv(batch_size=batch, env_id=0, seed=0, fresh_layouts=fresh, validate_actions=False)
    steps, t0 = 0, time.perf_counter()
    for _ in range(episodes // batch):
        td = env.reset()
        for _t in range(env.budget):
            td = env.step(env.rand_action(td))["next"]
            steps += batch
    dt = time.perf_counter() - t0
    return {"episodes_per_s": (episodes // batch) * batch / dt, "steps_per_s": steps / dt}


def bench_floor(repeats_inner: int = 200) -> dict:
    """ms per 10-step rollout of 64 rows: TorchRL's loop alone (``floor``) and with the real env's logic (``env``)."""
    from tensordict.nn import TensorDictModule

    from keys_rl import SemanticMapEnv
    from keys_rl.envs.rollout import rollout_episodes

    real = SemanticMapEnv(batch_size=64, env_id=0, seed=0)
    obs = real.reset()
    action = real.rand_action(obs.clone())["action"]
    step = real._step(obs.clone().set("action", action))
    for key in ("done", "terminated", "truncated"):  # no row ends: every rollout takes all 10 steps
        step[key] = torch.zeros_like(step[key])
    obs = obs.exclude("action")

    class Fixed(SemanticMapEnv):
        def _reset(self, tensordict=None, **kwargs):
            return obs.clone(False)

        def _step(self, tensordict):
            return step.clone(False)

    policy = TensorDictModule(lambda mask: action, in_keys=["action_mask"], out_keys=["action"])
    out = {}
    for name, env in (("floor", Fixed(batch_size=64, env_id=0, seed=0)), ("env", real)):
        env.validate_actions = False  # the fixed action may be one the real env's episode has already taken
        times = []
        for _ in range(repeats_inner):
            t0 = time.perf_counter()
            rollout_episodes(env, 10, policy)
            times.append(time.perf_counter() - t0)
        out[f"{name}_ms_per_rollout"] = statistics.median(times) * 1e3
    return out


def compose(overrides):
    from hydra import compose as hcompose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hcompose("config", overrides=overrides)


def bench_train(episodes: int, threads: int, agents: int = 1, overrides=()) -> dict:
    """``train(cfg)`` episodes/s without the final evaluation; ``overrides`` are added (e.g. ``["model=pyg"]``)."""
    from keys_rl.train import train

    with tempfile.TemporaryDirectory() as tmp:
        cfg = compose([f"train.episodes={episodes}", f"run_dir={tmp}", f"compute.threads={threads}", "eval.env_sets=[]",
                       "eval.baselines=[]", "log.plot=false", "log.logger=none", "train.progress=false",
                       f"agents={agents}", "train.snapshot_every=0", *overrides])
        m = train(cfg)
    if agents > 1:
        return {"episodes_per_s": m["agents"][0]["training"]["stack_episodes_per_second"]}
    return {"episodes_per_s": m["training"]["episodes_per_second"]}


def bench_bare(episodes: int) -> dict:
    from bare_reinforce import bare_train, config_settings

    # the default config's math: batch, learning rate and its schedule, discount, env, seed
    return {"episodes_per_s": bare_train(episodes, **config_settings(compose([])))["episodes_per_second"]}


def interleaved(fns: dict, repeats: int) -> dict:
    """Runs ``fns`` in turn ``repeats`` times (a, b, a, b, ...): a slow drift of a shared machine hits every one alike.

    Returns each one's median and, per repeat, the ratio of the first one's time to every other one's.
    """
    runs = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            runs[name].append(fn())
    out = {name: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for name, rs in runs.items()}
    first = next(iter(fns))
    for name in list(fns)[1:]:  # per-repeat ratio of episodes/s: name / first
        out[f"{name}_over_{first}_per_repeat"] = [b["episodes_per_s"] / a["episodes_per_s"]
                                                   for a, b in zip(runs[first], runs[name])]
    return out


def bench_eval(policy, episodes: int) -> dict:
    from omegaconf import OmegaConf

    from keys_rl.evaluate import evaluate

    env_cfg = OmegaConf.load(ROOT / "conf" / "env" / "paper.yaml")
    t0 = time.perf_counter()
    evaluate(policy, env_cfg, "train", episodes, seed=0, batch_size=1000, progress=False)
    return {"episodes_per_s": episodes / (time.perf_counter() - t0)}


def bench_train_evaluated(episodes: int, threads: int) -> None:
    """``train(cfg)`` of the default config as the Quick start runs it (final evaluation and baselines included)."""
    from keys_rl.train import train

    with tempfile.TemporaryDirectory() as tmp:
        train(compose([f"train.episodes={episodes}", f"run_dir={tmp}", f"compute.threads={threads}", "log.plot=false",
                       "train.progress=false"]))


def peak_rss_mib() -> float:
    """This process's peak resident memory in MiB.

    ``VmHWM`` of ``/proc/self/status`` where there is one: on Linux ``getrusage``'s
    ``ru_maxrss`` of a process started by ``fork`` + ``exec`` also counts the parent's
    resident memory at the fork, so a subprocess of a big benchmark process would report
    the parent's size.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return rss / 1024 / (1024 if sys.platform == "darwin" else 1)  # macOS: bytes, Linux: KiB


def bench_memory(episodes: int, threads: int) -> dict:
    """Peak resident memory of a default training run with its final evaluation, in a subprocess of its own."""
    code = (
        "import sys; sys.path.insert(0, %r); import throughput; "
        "throughput.bench_train_evaluated(%d, %d); print(throughput.peak_rss_mib())"
    ) % (str(ROOT / "benchmarks"), episodes, threads)
    out = subprocess.run([sys.executable, "-W", "ignore", "-c", code], capture_output=True, text=True, check=True)
    return {"peak_rss_mb": float(out.stdout.strip().splitlines()[-1])}


def main():
    ap = argparse.ArgumentParser(description="keys_rl throughput benchmark")
    ap.add_argument("--parts", nargs="+", default=["env", "train", "eval", "memory"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--train-episodes", type=int, default=3200)
    ap.add_argument("--eval-episodes", type=int, default=5000)
    ap.add_argument("--agents", type=int, default=10)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    from keys_rl.compute.process import keep_freed_memory

    torch.set_num_threads(args.threads)
    # the allocator setting of every entry point, for every part of the run, the bare loop included
    reuse = keep_freed_memory()
    res: dict = {"threads": args.threads, "cpu": os.cpu_count(), "torch": torch.__version__, "malloc_reuse": reuse}
    if "env" in args.parts:
        res["env_fixed"] = median_of(lambda: bench_env(1000, args.eval_episodes, False), args.repeats)
        res["env_fresh"] = median_of(lambda: bench_env(1000, args.eval_episodes, True), args.repeats)
    if "train" in args.parts:  # interleaved: framework, bare, framework, ...
        runs = interleaved({"train_framework": lambda: bench_train(args.train_episodes, args.threads),
                            "train_bare": lambda: bench_bare(args.train_episodes)}, args.repeats)
        res["train_framework"], res["train_bare"] = runs["train_framework"], runs["train_bare"]
        res["framework_over_bare_per_repeat"] = runs["train_bare_over_train_framework_per_repeat"]
        res["framework_over_bare"] = statistics.median(res["framework_over_bare_per_repeat"])
    if "eval" in args.parts:
        from keys_rl.nn import build_actor
        from keys_rl.world import Ontology

        learned = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, Ontology.load("paper"))
        for name, pol in (("random", "random"), ("oracle", "oracle"), ("learned", learned)):
            res[f"eval_{name}"] = median_of(lambda: bench_eval(pol, args.eval_episodes), args.repeats)
    if "floor" in args.parts:
        res["torchrl_floor"] = median_of(bench_floor, args.repeats)
    if "agents" in args.parts:  # interleaved: one agent, the stack, one agent, ...
        stack = f"agents_stack{args.agents}"
        runs = interleaved({"agents_single": lambda: bench_train(args.train_episodes, args.threads),
                            stack: lambda: bench_train(args.train_episodes, args.threads, args.agents)}, args.repeats)
        res["agents_single"], res[stack] = runs["agents_single"], runs[stack]
        res["stack_over_sequential_per_repeat"] = runs[f"{stack}_over_agents_single_per_repeat"]
        res["stack_over_sequential"] = statistics.median(res["stack_over_sequential_per_repeat"])
    if "memory" in args.parts:
        res["train_memory"] = bench_memory(args.train_episodes, args.threads)
    print(f"{'measure':<28}{'value':>14}")
    for k, v in res.items():
        if isinstance(v, dict):
            for kk, vv in v.items():
                print(f"{k + '.' + kk:<28}{vv:>14.1f}")
        elif isinstance(v, float):
            print(f"{k:<28}{v:>14.3f}")
        elif isinstance(v, list):
            print(f"{k:<28}{' '.join(f'{x:.3f}' for x in v):>14}")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
