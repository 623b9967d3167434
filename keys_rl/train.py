"""Training: the paper's GCN policy with REINFORCE on one environment, then evaluation.

``python -m keys_rl.train`` (Hydra, ``conf/config.yaml``) runs :func:`train`; tests and
scripts call :func:`train` directly with a composed config. One iteration is:

1. **collect** one *wave*: ``env.rollout(budget, actor, break_when_all_done=True)`` on the
   training env with ``train.batch_size`` rows — every row plays exactly one full episode
   from a fresh reset. Finished rows are not reset and their later entries are padding,
   so every episode is complete and sampled by the current weights: the REINFORCE returns
   are exact and the update is on-policy. (A :class:`~torchrl.collectors.Collector` with
   a fixed ``frames_per_batch`` cuts episodes at batch borders and would need an episode
   buffer that mixes weights across updates.) With ``train.reuse_logits`` (default) the
   actor is wrapped in :class:`~keys_rl.nn.EpisodeParamsCache`: the network runs once
   per episode and every step samples from those logits with its current mask — the
   same distribution as running the network at every step, several times cheaper.
   Those logits are computed with gradients (``keep_graph``) and handed to the loss, so
   the network runs once per update. :func:`~keys_rl.rollout.rollout_episodes` gives that
   rollout's result from TorchRL's manual loop (``env.step`` and ``env.step_mdp``) without
   copying the map into every stored step (same entries, the map as a broadcast view). The
   sampler draws the wave's uniform numbers when it starts
   (:class:`~keys_rl.nn.WaveUniforms`), so no step has to read on the host how many
   rows still play to keep the random stream, or an agent of a stack, right.
2. **update**: :class:`~keys_rl.objectives.ReinforceLoss` on the ``[B, T]`` rollout,
   Adam step.

With ``agents=K`` the same loop trains ``K`` independent agents at once
(:mod:`keys_rl.envs.stack`): rows ``[kB, (k+1)B)`` of every batch are agent ``k``'s, and
agent ``k`` ends with the weights of its single run (see :func:`agent_configs`).
3. **log**: success rate, steps to target (successful episodes) and return, averaged over
   ``log.every`` episodes, to a TorchRL logger (CSV by default) and the progress bar.

At the end the checkpoint (``policy.pt``: weights + resolved config) and a PNG of the
curves are written to the run directory, the policy is evaluated with
:func:`keys_rl.evaluate.evaluate` on ``eval.env_sets`` (and the ``eval.baselines`` on the
same episodes), and everything goes to ``metrics.json``.

Defaults vs. the paper. The paper trains with Adam at lr 1e-4 and (implicitly) one
episode per update; on 2 CPU cores 50,000 single-episode updates take far longer than
minutes, and lr 1e-4 over 50,000 / 64 updates does not converge. The defaults therefore
batch 64 episodes per update, use lr 3e-3 annealed (cosine) to 1e-4, a leave-one-out
batch-mean baseline and a discount of 0.5 (the paper states none);
``+experiment=paper_faithful`` restores the paper's recipe (lr 1e-4 constant, one episode
per update, no baseline).

Example:
    >>> from hydra import compose, initialize_config_dir
    >>> with initialize_config_dir(config_dir="/path/to/keys_rl/conf", version_base="1.3"):  # doctest: +SKIP
    ...     cfg = compose("config", overrides=["train.episodes=640", "run_dir=/tmp/run"])
    >>> metrics = train(cfg)  # doctest: +SKIP
    >>> metrics["train"]["success_rate"]  # doctest: +SKIP
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from keys_rl import keys as K
from keys_rl.checkpoint import load_weights, save_checkpoint
from keys_rl.envs import make_env
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.nn import EpisodeParamsCache, WaveUniforms, build_actor, make_actor, policy_net
from keys_rl.objectives import ReinforceLoss, episode_stats
from keys_rl.pretrain import resolve_pretrained
from keys_rl.resume import load_snapshot, save_snapshot
from keys_rl.rollout import EPISODE_STATIC_KEYS, rollout_episodes
from keys_rl.runtime import configure_process

__all__ = ["agent_configs", "build_loss", "train", "plot_curves"]

CURVE_KEYS = ("return", "success_rate", "steps_to_target", "loss", "entropy")


def _positive_int(value, field, fix):
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(field, value, "a positive integer", fix)
    return value


def build_loss(loss_cfg, actor, horizon: int, groups: int = 1) -> ReinforceLoss:
    """The loss of a ``loss`` config node (``conf/loss/*.yaml``); ``groups``: agents in a stack."""
    name = loss_cfg.get("name", "reinforce")
    if name != "reinforce":
        raise ConfigError("loss.name", name, "'reinforce' for keys_rl.train", "loss=reinforce")
    return ReinforceLoss(
        actor,
        gamma=loss_cfg.get("gamma", 1.0),
        baseline=loss_cfg.get("baseline", "none"),
        baseline_decay=loss_cfg.get("baseline_decay", 0.9),
        entropy_coeff=loss_cfg.get("entropy_coeff", 0.0),
        horizon=horizon,
        episode_static=True,  # GCNPolicyNet's logits depend only on the map and the target
        groups=groups,
    )


def _run_dir(cfg) -> Path:
    if cfg.get("run_dir"):
        return Path(cfg.run_dir)
    try:
        from hydra.core.hydra_config import HydraConfig

        return Path(HydraConfig.get().runtime.output_dir)
    except (ImportError, ValueError):
        return Path("outputs/train") / time.strftime("%Y-%m-%d/%H-%M-%S")


def _make_logger(log_cfg, run_dir: Path):
    kind = log_cfg.get("logger", "csv")
    if kind in (None, "none", ""):
        return None
    if kind not in ("csv", "tensorboard"):
        raise ConfigError("log.logger", kind, "csv, tensorboard or none", "log.logger=csv")
    from torchrl.record.loggers import get_logger

    try:
        return get_logger(kind, logger_name=str(run_dir), experiment_name="curves")
    except ImportError as err:
        raise ConfigError("log.logger", kind, f"an installed logger backend ({err})",
                          "pip install 'keys_rl[tensorboard]' or log.logger=csv") from None


def plot_curves(curve: list[dict], path: Path, title: str = "", references: dict | None = None) -> Path:
    """Saves return, success rate and steps to target vs. episodes as one PNG.

    Args:
        curve: points with ``episodes``, ``return``, ``success_rate``, ``steps_to_target``.
        path: the PNG file.
        title: figure title.
        references: ``{label: metrics}`` drawn as horizontal dashed lines on the success and
            steps panels (e.g. the final evaluation and the oracle on the same episodes).
    """
    from keys_rl.plotting import subplots

    x = [p["episodes"] for p in curve]
    fig, axes = subplots(1, 3, figsize=(13, 3.6))
    panels = (("return", "mean discounted return (training)"), ("success_rate", "success rate"),
              ("steps_to_target", "steps to target (successful episodes)"))
    for ax, (key, label) in zip(axes, panels):
        ax.plot(x, [p[key] for p in curve], lw=1.5, label="training episodes")
        for (name, ref), style in zip((references or {}).items(), ("--", ":", "-.")):
            if key in ref and ref[key] is not None and math.isfinite(ref[key]):
                ax.axhline(ref[key], ls=style, lw=1.2, color="k" if style == "--" else "tab:red",
                           label=f"{name}: {ref[key]:.3g}")
        ax.set_xlabel("training episodes")
        ax.set_title(label)
        ax.grid(alpha=0.3)
        if key != "return" and references:
            ax.legend(fontsize=8)
    axes[1].set_ylim(0, 1.02)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _make_schedule(tc, optim, updates: int):
    kind = tc.get("lr_schedule", "constant")
    if kind in (None, "constant"):
        return None
    if kind != "cosine":
        raise ConfigError("train.lr_schedule", kind, "constant or cosine", "train.lr_schedule=cosine")
    lr_min = float(tc.get("lr_min", 0.0))
    if not 0.0 <= lr_min <= float(tc.lr):
        raise ConfigError("train.lr_min", tc.get("lr_min"), f"a learning rate in [0, train.lr={tc.lr}]", "train.lr_min=1e-4")
    return torch.optim.lr_scheduler.CosineAnnealingLR(optim, T_max=max(updates, 1), eta_min=lr_min)


#: config fields that do not change a run's results (ignored when deciding to skip it)
_VOLATILE = ("threads", "malloc_reuse", "device", "run_dir", "skip_existing", "resume", "train.snapshot_every", "train.progress", "eval.progress", "proxy.progress",
             "log.logger", "log.plot")


def _flatten(d, prefix=""):
    out = {}
    for k, v in (d or {}).items():
        key = f"{prefix}{k}"
        out.update(_flatten(v, key + ".") if isinstance(v, dict) else {key: v})
    return out


def config_diff(old: dict, new: dict) -> list[str]:
    """Dotted keys whose values differ between two resolved configs, ignoring :data:`_VOLATILE`."""
    a, b = _flatten(old), _flatten(new)
    return [k for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)
            and not any(k == v or k.startswith(v + ".") for v in _VOLATILE)]


def finished_metrics(cfg, run_dir: Path, resolved: dict) -> dict | None:
    """The run directory's final ``metrics.json`` if it exists and was produced by this config.

    ``None`` (train again) when the file is missing, torn, lacks an ``eval.env_sets``
    entry, or records a config that differs outside :data:`_VOLATILE` (printed).
    """
    path = run_dir / "metrics.json"
    if not path.is_file():
        return None
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(old, dict) or any(not isinstance(old.get(s), dict) for s in cfg.eval.env_sets):
        return None
    if isinstance(old.get("config"), dict):
        diff = config_diff(old["config"], resolved)
        if diff:
            print(f"{path} was produced by another config ({', '.join(diff[:6])}{' ...' if len(diff) > 6 else ''}): "
                  "training again", flush=True)
            return None
    return old


def agent_configs(cfg, run_dir: Path) -> list[tuple]:
    """``[(config, run_dir)]`` of every agent of a run: itself for ``agents=1``, else one per agent.

    With ``agents=K > 1``, agent ``k`` gets ``seed = agent_seeds[k]`` (default
    ``seed + k``), ``env.id = agent_env_ids[k]`` (default ``env.id``), ``agents=1`` and
    the directory ``<run_dir>/agent<k>_env<id>_seed<seed>``: the config and directory a
    single run of it would have, so its ``metrics.json`` records the same config.
    """
    from omegaconf import OmegaConf

    K = _positive_int(cfg.get("agents", 1), "agents", "e.g. agents=10 (independent agents trained in one process)")
    if K == 1:
        if cfg.get("agent_seeds") or cfg.get("agent_env_ids"):
            raise ConfigError("agents", 1, "agents > 1 when agent_seeds or agent_env_ids are given",
                              "set agents to their length")
        return [(cfg, run_dir)]
    seeds = list(cfg.get("agent_seeds") or [int(cfg.seed) + k for k in range(K)])
    ids = list(cfg.get("agent_env_ids") or [int(cfg.env.id)] * K)
    for name, values in (("agent_seeds", seeds), ("agent_env_ids", ids)):
        if len(values) != K or any(isinstance(v, bool) or not isinstance(v, int) or v < 0 for v in values):
            raise ConfigError(name, values, f"a list of {K} non-negative integers (one per agent, agents={K})",
                              f"e.g. {name}=[{','.join(str(i) for i in range(K))}] or {name}=null")
    if len(set(zip(seeds, ids))) < K:
        raise ConfigError("agent_seeds", seeds, "a different (seed, env id) pair for every agent",
                          "agents with the same seed and env id would be identical")
    out = []
    for k, (seed, env_id) in enumerate(zip(seeds, ids)):
        c = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False)) if OmegaConf.is_config(cfg) else \
            OmegaConf.create(dict(cfg))
        sub = run_dir / f"agent{k}_env{env_id}_seed{seed}"
        c.merge_with({"seed": seed, "agents": 1, "agent_seeds": None, "agent_env_ids": None, "run_dir": str(sub),
                      "env": {"id": env_id}})
        out.append((c, sub))
    return out


def train(cfg) -> dict:
    """Trains the configured agent(s), evaluates them and writes the run directory.

    Args:
        cfg: the composed ``conf/config.yaml`` (an OmegaConf node or a nested mapping).

    Returns:
        The content of ``metrics.json``: ``{"train": {...}, "unseen_env": {...}}`` (one entry
        per ``eval.env_sets``, each the dict of :func:`keys_rl.evaluate.evaluate`),
        ``"baselines": {name: {env_set: {...}}}``, ``"steps_ratio_to_oracle"``
        ``{env_set: learned steps / oracle steps}``, ``"training"`` (episodes, updates,
        seconds, episodes per second, final window), ``"curve"`` (the logged points),
        ``"checkpoint"`` and ``"run_dir"``. With ``agents=K > 1``: ``{"agents": [one such
        dict per agent], "run_dir": ...}``.

    Run directory: ``policy.pt``, ``metrics.json``, ``training_curves.png``,
    ``curves/`` (TorchRL logger), and Hydra's ``.hydra/config.yaml`` when run by Hydra.
    ``metrics.json`` also records the resolved ``"config"`` and is written last and
    atomically: with ``skip_existing`` (default true) a run whose directory already holds
    the final ``metrics.json`` of the same config returns it without training
    (:func:`finished_metrics`), so re-running a multirun finishes only what is missing.
    With ``agents=K > 1`` (:mod:`keys_rl.envs.stack`) every agent gets such a directory of its
    own inside the run directory (:func:`agent_configs`; with ``.hydra/config.yaml``, so
    :mod:`keys_rl.report` finds it), and only unfinished agents are trained.
    """
    t_start = time.perf_counter()
    run_dir = _run_dir(cfg)
    members = agent_configs(cfg, run_dir)
    results = _train_agents(cfg, members, run_dir, stacked=int(cfg.get("agents", 1)) > 1, t_start=t_start)
    if len(members) == 1 and int(cfg.get("agents", 1)) == 1:
        return results[0]
    return {"agents": results, "run_dir": str(run_dir)}


def _train_agents(cfg, members: list[tuple], stack_dir: Path, *, stacked: bool, t_start: float) -> list[dict]:
    from omegaconf import OmegaConf

    resolved = [OmegaConf.to_container(c, resolve=True) if OmegaConf.is_config(c) else dict(c) for c, _ in members]
    results: list = [None] * len(members)
    if cfg.get("skip_existing", False):
        for k, ((c, d), r) in enumerate(zip(members, resolved)):
            results[k] = finished_metrics(c, d, r)
            if results[k] is not None:
                print(f"skipping {d}: its metrics.json is final (skip_existing=true)", flush=True)
    todo = [k for k, r in enumerate(results) if r is None]
    if not todo:
        return results
    threads = configure_process(cfg)
    tc, device = cfg.train, torch.device(cfg.device)
    episodes = _positive_int(tc.episodes, "train.episodes", "e.g. train.episodes=50000")
    B = _positive_int(tc.batch_size, "train.batch_size", "e.g. train.batch_size=64")
    every = _positive_int(cfg.log.every, "log.every", "e.g. log.every=1000")
    if not float(tc.lr) > 0:
        raise ConfigError("train.lr", tc.lr, "a positive learning rate", "e.g. train.lr=3e-3")
    for k in todo:
        members[k][1].mkdir(parents=True, exist_ok=True)
        if stacked:  # what Hydra writes for a single run: keys_rl.report finds the agent's directory
            (members[k][1] / ".hydra").mkdir(exist_ok=True)
            OmegaConf.save(OmegaConf.create(resolved[k]), members[k][1] / ".hydra" / "config.yaml")
            job_overrides = stack_dir / ".hydra" / "overrides.yaml"  # the sweep job's grid point, for the report
            if job_overrides.is_file():
                (members[k][1] / ".hydra" / "overrides.yaml").write_text(job_overrides.read_text())
    stack_dir.mkdir(parents=True, exist_ok=True)

    # ---------------------------------------------------------------- build
    # every agent exactly as a single run builds it: its seed, its env, its initial weights, and then
    # the state of the global RNG that samples its actions
    envs, actors, rng_states = [], [], []
    for k in todo:
        c = members[k][0]
        torch.manual_seed(c.seed)
        envs.append(make_env(c.env, "train", batch_size=B, seed=c.seed, device=device))
        actors.append(build_actor(c.model, c.vocab, envs[-1].ontology).to(device))
        pretrained = resolve_pretrained(c)  # a path, or "auto": pre-trains first if needed
        if pretrained is not None:
            load_weights(actors[-1], pretrained, model_cfg=c.model, vocab_cfg=c.vocab, ontology=envs[-1].ontology)
        rng_states.append(torch.cuda.get_rng_state(device) if device.type == "cuda" else torch.get_rng_state())
    # the sampler draws each wave's uniform numbers when it starts (WaveUniforms): from the global RNG, or in a stack
    # from one generator per agent, holding the state its single run's global RNG would have
    generators = None
    if not stacked:
        env = envs[0]
        uniforms = WaveUniforms(env.budget)
        actor = make_actor(policy_net(actors[0]), uniform=uniforms)  # actors[0]'s network, sampling per wave
    else:
        from keys_rl.envs import AgentStackEnv
        from keys_rl.nn import StackedPolicyNet

        generators = [torch.Generator(device=device) for _ in todo]
        for g, state in zip(generators, rng_states):
            g.set_state(state)
        env = AgentStackEnv(envs)
        uniforms = WaveUniforms(env.budget, generators, B)
        actor = make_actor(StackedPolicyNet([policy_net(a) for a in actors], B), uniform=uniforms)
    A = len(todo)
    loss_fn = build_loss(cfg.loss, actor, horizon=env.budget, groups=A).to(device)
    optim = torch.optim.Adam(actor.parameters(), lr=float(tc.lr))
    updates = -(-episodes // B)
    schedule = _make_schedule(tc, optim, updates)
    loggers = [_make_logger(cfg.log, members[k][1]) for k in todo]
    reuse = tc.get("reuse_logits", True)
    # with reuse_logits the network runs once per update: the logits of the wave, with gradients, serve the loss too
    # (waves: every rollout starts from a reset, so the cache never reads the step counter on the host)
    policy = EpisodeParamsCache(actor, keep_graph=True, waves=True) if reuse else actor
    cache = policy
    # the map, the target and (with the cache: computed once per episode) the logits are stored once per rollout
    static = (*EPISODE_STATIC_KEYS, K.LOGITS) if reuse else EPISODE_STATIC_KEYS

    # ---------------------------------------------------------------- loop
    from tqdm.auto import tqdm

    bar = tqdm(total=updates * B * A, unit="ep", desc="train" if A == 1 else f"train {A} agents",
               disable=not tc.get("progress", True), dynamic_ncols=True, mininterval=1.0)
    fresh_window = lambda: {k: 0.0 for k in ("n", "success", "steps", "return", "loss", "entropy", "updates")}  # noqa: E731
    curves, windows = [[] for _ in todo], [fresh_window() for _ in todo]
    done_eps, first, t_loop = 0, 0, time.perf_counter()
    snap_every = max(1, int(tc.get("snapshot_every", 0) or 0) // B) if tc.get("snapshot_every") else 0
    snap_config = resolved[0] if not stacked else {"agents": [resolved[k] for k in todo]}
    if cfg.get("resume"):
        def same_config(old: dict) -> bool:  # a stack's snapshot: the same agents with the same configs
            if not stacked:
                return not config_diff(old, snap_config)
            mine, theirs = snap_config["agents"], old.get("agents") or []
            return len(mine) == len(theirs) and not any(config_diff(a, b) for a, b in zip(theirs, mine))

        state = load_snapshot(stack_dir, actor=actor, optim=optim, loss_fn=loss_fn, schedule=schedule, env=env,
                              generators=generators, accept=same_config)
        if state is not None:
            first, done_eps = state["update"], state["done_eps"]
            curves, windows = (state["curve"], state["window"]) if stacked else ([state["curve"]], [state["window"]])
            bar.update(done_eps * A)
            print(f"resumed {stack_dir} at episode {done_eps}", flush=True)
    nets = [policy_net(a) for a in actors]
    for update in range(first, updates):
        if snap_every and update > first and update % snap_every == 0:
            save_snapshot(stack_dir, actor=actor, optim=optim, loss_fn=loss_fn, schedule=schedule, env=env,
                          generators=generators, update=update, done_eps=done_eps,
                          curve=curves if stacked else curves[0], window=windows if stacked else windows[0],
                          config=snap_config)
        # collect: one full episode per row, sampled by the current weights
        uniforms.new_wave()
        if reuse:
            cache.reset_cache()
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            rollout = rollout_episodes(env, env.budget, policy, static_keys=static)  # = env.rollout(...)
        kept = None
        if reuse and cache.graph_params is not None:  # the wave's logits with gradients: the loss's forward pass
            kept, cache.graph_params = cache.graph_params, None
        # update
        out = loss_fn(rollout, episode_params=kept)
        loss = sum(v for k, v in out.items() if k.startswith("loss_"))
        if not torch.isfinite(loss):
            raise KeysRLError(
                f"the training loss became {loss.item()} at episode {done_eps} of {stack_dir}; stopped before the "
                "update so the weights stay finite (the last snapshot, if any, is resume.pt). Fix: lower train.lr "
                "or set train.max_grad_norm, then rerun (resume=true continues from the snapshot)."
            )
        optim.zero_grad(set_to_none=True)
        loss.backward()
        if tc.get("max_grad_norm"):
            for net in nets:  # per agent: a norm over the stack would couple the agents
                torch.nn.utils.clip_grad_norm_(net.parameters(), float(tc.max_grad_norm))
        optim.step()
        if schedule is not None:
            schedule.step()
        # log
        stats = episode_stats(rollout)
        ok, steps = stats["success"].view(A, B), stats["steps"].view(A, B)
        agent_loss = out["group_loss"] if stacked else loss.detach().reshape(1)
        ret, ent = out["return"].reshape(-1).tolist(), out["entropy"].reshape(-1).tolist()
        successes, step_sums, losses = ok.sum(1).tolist(), (steps * ok).sum(1).tolist(), agent_loss.tolist()
        done_eps += B
        bar.update(B * A)
        for j in range(A):
            w = windows[j]
            w["n"] += B
            w["success"] += successes[j]
            w["steps"] += step_sums[j]
            w["return"] += ret[j] * B
            w["loss"] += losses[j]
            w["entropy"] += ent[j]
            w["updates"] += 1
            if w["n"] >= every or done_eps >= updates * B:
                point = {
                    "episodes": done_eps,
                    "return": w["return"] / w["n"],
                    "success_rate": w["success"] / w["n"],
                    "steps_to_target": w["steps"] / max(w["success"], 1),
                    "loss": w["loss"] / w["updates"],
                    "entropy": w["entropy"] / w["updates"],
                }
                curves[j].append(point)
                if loggers[j] is not None:
                    for key in CURVE_KEYS:
                        loggers[j].log_scalar(key, point[key], step=done_eps)
                if j == 0:
                    bar.set_postfix(success=f"{point['success_rate']:.3f}", steps=f"{point['steps_to_target']:.2f}",
                                    refresh=False)
                windows[j] = fresh_window()
    bar.close()
    train_seconds = time.perf_counter() - t_loop

    baseline_cache: dict = {}
    for j, k in enumerate(todo):
        c, d = members[k]
        info = {"episodes": done_eps, "updates": updates, "batch_size": B, "threads": threads,
                "seconds": train_seconds, "episodes_per_second": done_eps / train_seconds,
                "final_window": curves[j][-1] if curves[j] else None, "fresh_layouts": bool(c.env.fresh_layouts)}
        if stacked:
            info.update({"stacked_agents": A, "stack_episodes_per_second": done_eps * A / train_seconds})
        results[k] = _finish(c, d, resolved[k], actors[j], envs[j].ontology, curves[j], info, baseline_cache, t_start)
    return results


def _finish(cfg, run_dir: Path, resolved: dict, actor, ontology, curve: list, info: dict, baseline_cache: dict,
            t_start: float) -> dict:
    """Saves one agent's checkpoint, evaluates it (and the baselines), writes its plot and ``metrics.json``."""
    from keys_rl.evaluate import evaluate

    device = torch.device(cfg.device)
    ckpt = save_checkpoint(run_dir / cfg.get("checkpoint", "policy.pt"), actor, model_cfg=cfg.model,
                           vocab_cfg=cfg.vocab, ontology=ontology, config=resolved,
                           extra={"episodes": info["episodes"], "updates": info["updates"], "env_id": cfg.env.id,
                                  "seed": cfg.seed})
    ev = cfg.eval
    metrics: dict = {}
    actor.eval()
    for env_set in ev.env_sets:
        torch.manual_seed(ev.seed)
        metrics[env_set] = evaluate(actor, cfg.env, env_set, ev.episodes, seed=ev.seed, batch_size=ev.batch_size,
                                    device=device, progress=ev.get("progress", False), policy_name=str(ckpt))
    metrics["baselines"] = {}
    for name in ev.get("baselines") or []:
        metrics["baselines"][name] = {}
        for env_set in ev.env_sets:
            key = (name, env_set, int(cfg.env.id))  # agents of a stack differ only in seed and env id
            if key not in baseline_cache:
                torch.manual_seed(ev.seed)
                baseline_cache[key] = evaluate(name, cfg.env, env_set, ev.episodes, seed=ev.seed,
                                               batch_size=ev.batch_size, device=device, progress=False)
            metrics["baselines"][name][env_set] = baseline_cache[key]
    if "oracle" in metrics["baselines"]:
        metrics["steps_ratio_to_oracle"] = {
            s: metrics[s]["steps_to_target"] / metrics["baselines"]["oracle"][s]["steps_to_target"] for s in ev.env_sets
        }
    metrics["training"] = info
    metrics["curve"] = curve
    if cfg.log.get("plot", True) and curve:
        refs = {}
        if "train" in metrics:
            refs[f"learned, {ev.episodes} eval episodes"] = metrics["train"]
            if "oracle" in metrics["baselines"]:
                refs["exact oracle, same episodes"] = metrics["baselines"]["oracle"]["train"]
        tc = cfg.train
        plot_curves(curve, run_dir / "training_curves.png", references=refs,
                    title=f"env {cfg.env.id}, seed {cfg.seed}: batch {tc.batch_size}, lr {tc.lr}, gamma {cfg.loss.gamma}, "
                          f"baseline {cfg.loss.baseline}, vocab {cfg.vocab.source}/{cfg.vocab.preprocess}")
    metrics["checkpoint"], metrics["run_dir"] = str(ckpt), str(run_dir)
    metrics["config"] = resolved
    metrics["seconds_total"] = time.perf_counter() - t_start
    tmp = run_dir / "metrics.json.tmp"
    tmp.write_text(json.dumps(_json_safe(metrics), indent=2) + "\n")
    os.replace(tmp, run_dir / "metrics.json")
    return metrics


def _summary(m: dict) -> str:
    if "agents" in m:
        t = m["agents"][0]["training"]
        head = (f"trained {len(m['agents'])} agents x {t['episodes']} episodes in {t['seconds']:.0f} s "
                f"({t.get('stack_episodes_per_second', t['episodes_per_second']):.0f} episodes/s together)"
                if "stacked_agents" in t else f"{len(m['agents'])} agents, all finished before")
        body = "\n".join(f"{Path(a['run_dir']).name:<26}" + "".join(
            f"  {s} {r['success_rate']:.3f} / {r['steps_to_target']:.2f}" for s, r in a.items()
            if isinstance(r, dict) and "success_rate" in r) for a in m["agents"])
        return f"{head}\n{body}\nrun dir: {m['run_dir']}"
    lines = [f"trained {m['training']['episodes']} episodes in {m['training']['seconds']:.0f} s "
             f"({m['training']['episodes_per_second']:.0f} episodes/s)"]
    for env_set, r in m.items():
        if isinstance(r, dict) and "success_rate" in r:
            oracle = m["baselines"].get("oracle", {}).get(env_set)
            extra = f"   oracle {oracle['success_rate']:.3f} / {oracle['steps_to_target']:.2f}" if oracle else ""
            lines.append(f"{env_set:<14} success {r['success_rate']:.3f}  steps {r['steps_to_target']:.2f}{extra}")
    lines.append(f"run dir: {m['run_dir']}")
    return "\n".join(lines)


def _main(cfg) -> dict:
    metrics = train(cfg)
    print(_summary(metrics))
    return metrics


def _hydra_entry():
    import hydra

    from keys_rl.cli import check_overrides, run_cli

    check_overrides("config")  # a typo in a key: did-you-mean, exit 2
    main = hydra.main(version_base="1.3", config_path="../conf", config_name="config")(run_cli(_main))
    return main()


if __name__ == "__main__":
    _hydra_entry()
