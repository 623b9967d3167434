"""Training: the paper's GCN policy with REINFORCE on one environment, then evaluation.

``python -m keys_rl.train`` (Hydra, ``conf/config.yaml``) runs :func:`train`; tests and
scripts call :func:`train` directly with a composed config. It reads top to bottom as
**build** (the env, the actor, the loss, the optimiser: :func:`_build`), **loop** (collect,
update, log: :func:`_loop`) and **finish** (checkpoint, evaluation, ``metrics.json``:
:func:`_finish`); the builders and bookkeeping live beside it (:mod:`keys_rl.train.builders`, :mod:`~keys_rl.train.runs`, :mod:`~keys_rl.curves`).

One update is:

1. **collect** one *wave*: every one of the ``train.batch_size`` rows of the training env
   plays exactly one full episode from a fresh reset
   (:func:`~keys_rl.envs.rollout.rollout_episodes`, the result of ``env.rollout(budget, actor,
   break_when_all_done=True)``). Every episode is complete and sampled by the current
   weights, so the REINFORCE returns are exact and the update is on-policy (a
   :class:`~torchrl.collectors.Collector` with a fixed ``frames_per_batch`` cuts episodes
   at batch borders). With ``compute.reuse_logits`` (``compute=fast|fastest``) the actor is wrapped in
   :class:`~keys_rl.nn.EpisodeParamsCache`: the network runs once per episode, every step
   samples from those logits with its current mask (the same distribution), and the
   logits, computed with gradients, serve the loss too. The sampler draws the wave's
   uniform numbers when it starts (:class:`~keys_rl.nn.WaveUniforms`).
2. **update**: :class:`~keys_rl.objectives.ReinforceLoss` on the ``[B, T]`` rollout, Adam.
3. **log**: success rate, steps to target (successful episodes), return, loss and entropy,
   averaged over ``log.every`` episodes, to a TorchRL logger and the progress bar.

With ``agents=K`` the same loop trains ``K`` independent agents at once
(:class:`~keys_rl.envs.AgentStackEnv`, :class:`~keys_rl.nn.StackedPolicyNet`): rows
``[kB, (k+1)B)`` of every batch are agent ``k``'s, and agent ``k`` ends with the weights of
its single run (see :func:`~keys_rl.train.runs.agent_configs`).

Defaults vs. the paper. The paper trains with Adam at lr 1e-4 and (implicitly) one
episode per update; lr 1e-4 over 50,000 / 64 updates does not converge. The defaults
(``conf/``) batch 64 episodes per update, use lr 3e-3 annealed (cosine) to 1e-4, a
leave-one-out batch-mean baseline and a discount of 0.5 (the paper states none);
``+experiment=paper_faithful`` restores the paper's recipe.

Example:
    >>> from hydra import compose, initialize_config_dir
    >>> with initialize_config_dir(config_dir="/path/to/keys_rl/conf", version_base="1.3"):  # doctest: +SKIP
    ...     cfg = compose("config", overrides=["train.episodes=640", "run_dir=/tmp/run"])
    >>> metrics = train(cfg)  # doctest: +SKIP
    >>> metrics["train"]["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import hydra
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from keys_rl import keys as K
from keys_rl.algos import train_actor_critic
from keys_rl.baselines import check_baseline_names
from keys_rl.store.checkpoint import load_weights, save_checkpoint
from keys_rl.cli import check_overrides, run_cli
from keys_rl.conf import CONF_DIR
from keys_rl.envs import AgentStackEnv, make_env
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.evaluate import evaluate_run
from keys_rl.nn import (EpisodeParamsCache, StackedPolicyNet, WaveUniforms, build_actor, make_actor, policy_net,
                        reads_history)
from keys_rl.objectives import episode_stats
from keys_rl.pretrain import resolve_pretrained
from keys_rl.store.resume import load_snapshot, save_snapshot
from keys_rl.envs.rollout import EPISODE_STATIC_KEYS, rollout_episodes
from keys_rl.compute import Compute
from keys_rl.config_keys import config_diff
from keys_rl.train.builders import build_loss, check_history_config, make_schedule
from keys_rl.curves import CURVE_KEYS, CurveWindow, format_run_summary, make_logger, plot_curves
from keys_rl.train.runs import agent_configs, finished_metrics, run_directory, write_metrics

__all__ = ["train"]


def train(cfg) -> dict:
    """Trains the configured agent(s), evaluates them and writes the run directory.

    Args:
        cfg: the composed ``conf/config.yaml`` (an OmegaConf node).

    Returns:
        The content of ``metrics.json``: ``{"train": {...}, "unseen_env": {...}}`` (one entry
        per ``eval.env_sets``, each the dict of :func:`keys_rl.evaluate.evaluate`),
        ``"baselines": {name: {env_set: {...}}}``, ``"steps_ratio_to_<name>"`` for each of them
        (``steps_ratio_to_oracle``, ``steps_ratio_to_oracle_prior``, ...) ``{env_set: learned steps /
        baseline steps}``, ``"training"`` (episodes, updates,
        seconds, episodes per second, the pre-trained checkpoint used, final window),
        ``"curve"`` (the logged points), ``"checkpoint"`` and ``"run_dir"``. With
        ``agents=K > 1``: ``{"agents": [one such dict per agent], "run_dir": ...}``.

    Run directory: ``policy.pt``, ``metrics.json``, ``training_curves.png``,
    ``curves/`` (TorchRL logger), and Hydra's ``.hydra/config.yaml`` when run by Hydra.
    ``metrics.json`` also records the resolved ``"config"`` and is written last and
    atomically: with ``skip_existing`` a run whose directory already holds the final
    ``metrics.json`` of the same config returns it without training, so re-running a
    multirun finishes only what is missing. With ``agents=K > 1`` every agent gets such a
    directory of its own inside the run directory (with ``.hydra/config.yaml``, so
    :mod:`keys_rl.report` finds it), and only unfinished agents are trained.
    """
    t_start = time.perf_counter()
    run_dir = run_directory(cfg)
    members = agent_configs(cfg, run_dir)
    stacked = cfg.agents > 1
    resolved = [OmegaConf.to_container(c, resolve=True) for c, _ in members]
    results = [finished_metrics(c, d, r) if cfg.skip_existing else None for (c, d), r in zip(members, resolved)]
    for (_, d), r in zip(members, results):
        if r is not None:
            print(f"skipping {d}: its metrics.json is final (skip_existing=true)", flush=True)
    todo = [k for k, r in enumerate(results) if r is None]
    if todo:
        compute = Compute.from_config(cfg.compute)
        threads = compute.configure_process(cfg)
        _check_train_config(cfg, compute)
        _prepare_dirs([members[k][1] for k in todo], [resolved[k] for k in todo], run_dir, stacked)
        if cfg.algo.name != "reinforce":  # ppo | a2c: TorchRL's stock losses on a Collector (keys_rl.algos)
            run = train_actor_critic(cfg, run_dir, threads, compute)
            return _finish(cfg, run_dir, resolved[0], run["actor"], run["ontology"], run["curve"], run["info"], {},
                           t_start)
        run = _build(cfg, [members[k] for k in todo], stacked, compute)  # build
        t_loop = time.perf_counter()
        curve, done_eps, resumed_at = _loop(cfg, run, run_dir)  # loop
        seconds = time.perf_counter() - t_loop
        baseline_cache: dict = {}
        for j, k in enumerate(todo):  # finish
            info = {"episodes": done_eps, "updates": run.updates, "batch_size": run.batch, "threads": threads,
                    "compute": compute.name,
                    "seconds": seconds, "episodes_per_second": (done_eps - resumed_at) / seconds,
                    "resumed_at": resumed_at, "pretrained": run.pretrained[j],
                    "final_window": curve.curves[j][-1] if curve.curves[j] else None,
                    "fresh_layouts": bool(members[k][0].env.fresh_layouts)}
            if stacked:
                info.update({"stacked_agents": run.agents, "stack_episodes_per_second": done_eps * run.agents / seconds})
            results[k] = _finish(members[k][0], members[k][1], resolved[k], run.actors[j], run.envs[j].ontology,
                                 curve.curves[j], info, baseline_cache, t_start)
    return {"agents": results, "run_dir": str(run_dir)} if stacked else results[0]


def _check_train_config(cfg, compute: Compute) -> None:
    """What needs several keys at once (single values: :mod:`keys_rl.config_values`, checked by configure_process)."""
    check_history_config(cfg)
    check_baseline_names(cfg.eval.baselines)
    if cfg.agents > 1 and compute.sampler == "torchrl":
        raise ConfigError("compute", compute.name, "fast or fastest with agents > 1 (a stack draws each agent's goals "
                          "from that agent's own random stream, which TorchRL's sampler cannot)",
                          "compute=fast, or agents=1")


def _prepare_dirs(dirs: list[Path], resolved: list[dict], stack_dir: Path, stacked: bool) -> None:
    """Creates the run directories; a stack's agents get what Hydra writes for a single run (for the report)."""
    for d, r in zip(dirs, resolved):
        d.mkdir(parents=True, exist_ok=True)
        if stacked:
            (d / ".hydra").mkdir(exist_ok=True)
            OmegaConf.save(OmegaConf.create(r), d / ".hydra" / "config.yaml")
            job_overrides = stack_dir / ".hydra" / "overrides.yaml"  # the sweep job's grid point
            if job_overrides.is_file():
                (d / ".hydra" / "overrides.yaml").write_text(job_overrides.read_text())
    stack_dir.mkdir(parents=True, exist_ok=True)


@dataclass
class _Run:
    """What :func:`_build` makes and :func:`_loop` uses."""

    envs: list
    actors: list
    pretrained: list
    env: object
    actor: object
    policy: object
    uniforms: WaveUniforms | None
    generators: list | None
    loss_fn: object
    optim: torch.optim.Optimizer
    schedule: object
    loggers: list
    static: tuple
    lean_rollout: bool
    updates: int
    batch: int
    config: dict

    @property
    def agents(self) -> int:
        return len(self.actors)

    @property
    def stacked(self) -> bool:
        return self.generators is not None


def _build(cfg, members: list[tuple], stacked: bool, compute: Compute) -> _Run:
    """Every agent exactly as its single run builds it (seed, env, initial weights, then the RNG state that samples
    its actions), then the shared actor, loss, optimiser and schedule, in the forms ``compute`` names."""
    tc, device, B = cfg.train, compute.torch_device, cfg.train.batch_size
    configs = [c for c, _ in members]
    envs, actors, pretrained, rng_states = [], [], [], []
    for c in configs:
        torch.manual_seed(c.seed)
        envs.append(make_env(c.env, "train", batch_size=B, seed=c.seed, device=device))
        actors.append(build_actor(c.model, c.vocab, envs[-1].ontology, compute).to(device))
        path = resolve_pretrained(c)  # a path, or "auto": pre-trains first if needed
        if path is not None:
            load_weights(actors[-1], path, model_cfg=c.model, vocab_cfg=c.vocab, ontology=envs[-1].ontology)
        pretrained.append(None if path is None else str(path))
        rng_states.append(torch.cuda.get_rng_state(device) if device.type == "cuda" else torch.get_rng_state())
    generators = None
    if compute.sampler == "torchrl":  # compute=reference: TorchRL's sampler, the global RNG (one agent)
        env, uniforms = envs[0], None
        actor = make_actor(policy_net(actors[0]), sampler="torchrl")
    elif not stacked:  # the sampler's wave uniforms come from the global RNG
        env, uniforms = envs[0], WaveUniforms(envs[0].budget)
        actor = make_actor(policy_net(actors[0]), uniform=uniforms)
    else:  # one generator per agent, holding the state its single run's global RNG would have
        generators = [torch.Generator(device=device) for _ in configs]
        for g, state in zip(generators, rng_states):
            g.set_state(state)
        env = AgentStackEnv(envs)
        uniforms = WaveUniforms(env.budget, generators, B)
        actor = make_actor(StackedPolicyNet([policy_net(a) for a in actors], B), uniform=uniforms)
    loss_fn = build_loss(cfg, actor, compute, groups=len(configs)).to(device)
    optim = torch.optim.Adam(actor.parameters(), lr=float(tc.lr))
    updates = -(-tc.episodes // B)
    # with reuse_logits the network runs once per update: the wave's logits, with gradients, serve the loss too;
    # the map, the target and those logits are stored once per rollout (not for logits that read the history)
    reuse = compute.reuse_logits and not reads_history(actor)
    policy = EpisodeParamsCache(actor, keep_graph=True, waves=True) if reuse else actor
    static = (*EPISODE_STATIC_KEYS, K.LOGITS) if reuse else EPISODE_STATIC_KEYS
    resolved = [OmegaConf.to_container(c, resolve=True) for c in configs]
    return _Run(envs=envs, actors=actors, pretrained=pretrained, env=env, actor=actor, policy=policy,
                uniforms=uniforms, generators=generators, loss_fn=loss_fn, optim=optim,
                schedule=make_schedule(tc, optim, updates), loggers=[make_logger(cfg.log, d) for _, d in members],
                static=static, lean_rollout=compute.lean_rollout, updates=updates, batch=B,
                config=resolved[0] if not stacked else {"agents": resolved})


def _loop(cfg, run: _Run, stack_dir: Path) -> tuple[CurveWindow, int, int]:
    """Collect / update / log until ``train.episodes``; returns the curves, the episodes done and where it resumed."""
    tc, A, B = cfg.train, run.agents, run.batch
    bar = tqdm(total=run.updates * B * A, unit="ep", desc="train" if A == 1 else f"train {A} agents",
               disable=not tc.progress, dynamic_ncols=True, mininterval=1.0)
    curve, first, done_eps = CurveWindow(cfg.log.every, A), 0, 0
    if cfg.resume:
        state = _resume(run, stack_dir)
        if state is not None:
            first, done_eps = state["update"], state["done_eps"]
            curve = CurveWindow(cfg.log.every, A, (state["curve"], state["window"]) if run.stacked
                                else ([state["curve"]], [state["window"]]))
            bar.update(done_eps * A)
            print(f"resumed {stack_dir} at episode {done_eps}", flush=True)
    resumed_at = done_eps
    snap_every = max(1, tc.snapshot_every // B) if tc.snapshot_every else 0
    for update in range(first, run.updates):
        if snap_every and update > first and update % snap_every == 0:
            _snapshot(run, stack_dir, update, done_eps, curve)
        rollout, kept = _collect(run)
        out = _update(cfg, run, rollout, kept, done_eps, stack_dir)
        done_eps += B
        bar.update(B * A)
        _log(run, curve, rollout, out, done_eps, bar)
    bar.close()
    return curve, done_eps, resumed_at


def _collect(run: _Run):
    """One wave: a full episode per row, sampled by the current weights; with the episode cache, also its logits."""
    if run.uniforms is not None:
        run.uniforms.new_wave()
    cache = run.policy if isinstance(run.policy, EpisodeParamsCache) else None
    if cache is not None:
        cache.reset_cache()
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        if run.lean_rollout:
            rollout = rollout_episodes(run.env, run.env.budget, run.policy, static_keys=run.static)
        else:  # compute=reference: TorchRL's own rollout
            rollout = run.env.rollout(run.env.budget, run.policy, break_when_all_done=True)
    kept = None
    if cache is not None and cache.graph_params is not None:  # the wave's logits with gradients
        kept, cache.graph_params = cache.graph_params, None
    return rollout, kept


def _update(cfg, run: _Run, rollout, kept, done_eps: int, stack_dir: Path) -> dict:
    """The loss on the rollout, one optimiser step (and the schedule's); refuses a non-finite loss before it."""
    out = run.loss_fn(rollout, episode_params=kept)
    loss = sum(v for k, v in out.items() if k.startswith("loss_"))
    if not torch.isfinite(loss):
        raise KeysRLError(
            f"the training loss became {loss.item()} at episode {done_eps} of {stack_dir}; stopped before the "
            "update so the weights stay finite (the last snapshot, if any, is resume.pt). Fix: lower train.lr "
            "or set train.max_grad_norm, then rerun (resume=true continues from the snapshot)."
        )
    run.optim.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.train.max_grad_norm:
        for actor in run.actors:  # per agent: a norm over the stack would couple the agents
            torch.nn.utils.clip_grad_norm_(policy_net(actor).parameters(), float(cfg.train.max_grad_norm))
    run.optim.step()
    if run.schedule is not None:
        run.schedule.step()
    out["agent_loss"] = out["group_loss"] if run.stacked else loss.detach().reshape(1)
    return out


def _log(run: _Run, curve: CurveWindow, rollout, out: dict, done_eps: int, bar) -> None:
    """Adds the update to each agent's window; a full window becomes a curve point, logged and shown."""
    A, B = run.agents, run.batch
    stats = episode_stats(rollout)
    ok, steps = stats["success"].view(A, B), stats["steps"].view(A, B)
    ret, ent = out["return"].reshape(-1).tolist(), out["entropy"].reshape(-1).tolist()
    successes, step_sums, losses = ok.sum(1).tolist(), (steps * ok).sum(1).tolist(), out["agent_loss"].tolist()
    for j in range(A):
        point = curve.add(j, episodes=done_eps, batch=B, successes=successes[j], step_sum=step_sums[j], ret=ret[j],
                          loss=losses[j], entropy=ent[j], last=done_eps >= run.updates * B)
        if point is None:
            continue
        if run.loggers[j] is not None:
            for key in CURVE_KEYS:
                run.loggers[j].log_scalar(key, point[key], step=done_eps)
        if j == 0:
            bar.set_postfix(success=f"{point['success_rate']:.3f}", steps=f"{point['steps_to_target']:.2f}",
                            refresh=False)


def _snapshot(run: _Run, stack_dir: Path, update: int, done_eps: int, curve: CurveWindow) -> None:
    curves, windows = curve.state()
    save_snapshot(stack_dir, actor=run.actor, optim=run.optim, loss_fn=run.loss_fn, schedule=run.schedule,
                  env=run.env, generators=run.generators, update=update, done_eps=done_eps,
                  curve=curves if run.stacked else curves[0], window=windows if run.stacked else windows[0],
                  config=run.config)


def _resume(run: _Run, stack_dir: Path) -> dict | None:
    """Restores ``<stack_dir>/resume.pt`` if it was written by the same config (a stack: the same agents)."""
    def same_config(old: dict) -> bool:
        if not run.stacked:
            return not config_diff(old, run.config)
        mine, theirs = run.config["agents"], old.get("agents") or []
        return len(mine) == len(theirs) and not any(config_diff(a, b) for a, b in zip(theirs, mine))

    return load_snapshot(stack_dir, actor=run.actor, optim=run.optim, loss_fn=run.loss_fn, schedule=run.schedule,
                         env=run.env, generators=run.generators, accept=same_config)


def _finish(cfg, run_dir: Path, resolved: dict, actor, ontology, curve: list, info: dict, baseline_cache: dict,
            t_start: float) -> dict:
    """Saves one agent's checkpoint, evaluates it (and the baselines), writes its plot and ``metrics.json``."""
    ckpt = save_checkpoint(run_dir / cfg.checkpoint, actor, model_cfg=cfg.model, vocab_cfg=cfg.vocab,
                           ontology=ontology, config=resolved,
                           extra={"episodes": info["episodes"], "updates": info["updates"], "env_id": cfg.env.id,
                                  "seed": cfg.seed, "pretrained": info["pretrained"]})
    metrics = evaluate_run(cfg, actor, str(ckpt), baseline_cache)
    metrics["training"], metrics["curve"] = info, curve
    if cfg.log.plot and curve:
        refs = {}
        if "train" in metrics:
            refs[f"learned, {cfg.eval.episodes} eval episodes"] = metrics["train"]
            if "oracle" in metrics["baselines"]:
                refs["exact oracle, same episodes"] = metrics["baselines"]["oracle"]["train"]
        tc = cfg.train
        plot_curves(curve, run_dir / "training_curves.png", references=refs,
                    title=f"env {cfg.env.id}, seed {cfg.seed}: batch {tc.batch_size}, lr {tc.lr}, gamma {cfg.train.gamma}, "
                          f"{cfg.algo.name} (baseline {cfg.algo.get('baseline', 'critic')}), vocab {cfg.vocab.source}/{cfg.vocab.preprocess}")
    metrics["checkpoint"], metrics["run_dir"] = str(ckpt), str(run_dir)
    metrics["config"] = resolved
    metrics["seconds_total"] = time.perf_counter() - t_start
    write_metrics(run_dir, metrics)
    return metrics


def _main(cfg) -> dict:
    metrics = train(cfg)
    print(format_run_summary(metrics))
    return metrics


def hydra_entry():
    """``python -m keys_rl.train``: the overrides checked first (a typo in a key: did-you-mean, exit 2)."""
    check_overrides("config")
    main = hydra.main(version_base="1.3", config_path=str(CONF_DIR), config_name="config")(run_cli(_main))
    return main()
