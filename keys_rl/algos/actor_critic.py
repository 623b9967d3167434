"""PPO and A2C on SemanticMapEnv from TorchRL's stock parts: ``Collector``, ``GAE``, ``ClipPPOLoss`` / ``A2CLoss``.

``python -m keys_rl.train algo=ppo`` (or ``algo=a2c``; ``conf/algo``) dispatches here
(:func:`train_actor_critic`) instead of REINFORCE's wave loop; the run's checkpoint,
evaluation and ``metrics.json`` are :mod:`keys_rl.train`'s, so the three algorithms are
compared on the same episodes. One iteration, as in TorchRL's own PPO examples:

1. **collect** ``algo.frames_per_batch`` frames with a :class:`~torchrl.collectors.Collector`
   over the ``train.batch_size`` rows of the training env (episodes run on across
   batches; the collector resets a row when its episode ends), sampled by the actor of
   :func:`keys_rl.nn.build_actor`;
2. **advantage**: :class:`~torchrl.objectives.value.GAE` with the critic of
   :func:`keys_rl.nn.build_critic` (recomputed before every epoch);
3. **update**: ``algo.epochs`` passes over the batch in minibatches of
   ``algo.minibatch_size`` frames drawn without replacement from a
   :class:`~torchrl.data.ReplayBuffer`, one Adam step each on the loss's
   ``loss_objective + loss_critic + loss_entropy``.

Training stops after ``train.episodes`` finished episodes or ``algo.max_seconds`` of the
loop, whichever comes first. The curve (success rate, steps, return, loss, entropy per
``log.every`` finished episodes) is logged as REINFORCE's is. Every ``train.snapshot_every``
finished episodes a batch boundary writes ``resume.pt`` (:func:`keys_rl.store.resume.save_snapshot`, with the
running episodes as ``extra``): ``resume=true`` continues from it to the uninterrupted run's weights.
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import A2CLoss, ClipPPOLoss
from torchrl.objectives.value import GAE

from keys_rl import keys as K
from keys_rl.store.atomic import atomic_torch_save
from keys_rl.store.checkpoint import load_weights
from keys_rl.envs import make_env
from keys_rl.errors import ConfigError, KeysRLError, check_int
from keys_rl.store.jsonio import plain
from keys_rl.compute import Compute
from keys_rl.nn import build_actor, build_critic
from keys_rl.pretrain import resolve_pretrained
from keys_rl.store.resume import load_snapshot, save_snapshot
from keys_rl.config_keys import config_diff
from keys_rl.curves import CURVE_KEYS, CurveWindow, make_logger

__all__ = ["ACTOR_CRITIC", "EpisodeTracker", "build_objective", "load_critic", "save_critic", "train_actor_critic"]

#: the ``algo`` names trained here (``reinforce`` is :mod:`keys_rl.train`'s own loop)
ACTOR_CRITIC = ("ppo", "a2c")
CRITIC_FILE = "critic.pt"
CRITIC_FORMAT = "keys_rl.critic"


def build_objective(algo_cfg, actor: nn.Module, critic: nn.Module) -> tuple[nn.Module, GAE]:
    """TorchRL's stock loss of ``algo_cfg.name`` and the GAE estimator that fills its ``advantage``.

    Args:
        algo_cfg: a ``conf/algo/ppo.yaml`` or ``a2c.yaml`` node.
        actor: the actor (:func:`keys_rl.nn.build_actor`); critic: :func:`keys_rl.nn.build_critic`'s.

    Returns:
        ``(loss_module, gae)``: a :class:`~torchrl.objectives.ClipPPOLoss` or
        :class:`~torchrl.objectives.A2CLoss`, and the :class:`~torchrl.objectives.value.GAE`
        to run on a batch (under ``no_grad``) before it.

    Example:
        >>> from hydra import compose, initialize_config_dir
        >>> from keys_rl.conf import CONF_DIR
        >>> from keys_rl.nn import build_actor, build_critic
        >>> from keys_rl.world import Ontology
        >>> with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        ...     cfg = compose("config", ["algo=ppo"]).algo  # conf/algo/ppo.yaml on conf/algo/_actor_critic.yaml
        >>> actor = build_actor({"gcn_channels": [64], "mlp_channels": [64, 32]}, None, Ontology.load("paper"))
        >>> loss, gae = build_objective(cfg, actor, build_critic(cfg.critic, actor))
        >>> type(loss).__name__, gae.deactivate_vmap
        ('ClipPPOLoss', True)
    """
    name = algo_cfg.name
    if name not in ACTOR_CRITIC:
        raise ConfigError("algo.name", name, f"one of reinforce, {', '.join(ACTOR_CRITIC)} (conf/algo/<name>.yaml)",
                          "e.g. algo=ppo")
    gae = GAE(gamma=float(algo_cfg.gamma), lmbda=float(algo_cfg.lmbda), value_network=critic, average_gae=False,
              deactivate_vmap=True)  # the critic works under vmap too, but the loop shares maps between rows: ~40x faster
    common = {"entropy_coeff": float(algo_cfg.entropy_coeff), "critic_coeff": float(algo_cfg.critic_coeff),
              "loss_critic_type": str(algo_cfg.loss_critic_type)}
    if name == "ppo":
        loss = ClipPPOLoss(actor, critic, clip_epsilon=float(algo_cfg.clip_epsilon),
                           normalize_advantage=bool(algo_cfg.normalize_advantage), **common)
    else:
        loss = A2CLoss(actor, critic, **common)
    return loss, gae


class EpisodeTracker:
    """The episodes that collector batches finish: per-row step and reward counters carried across batches.

    A collector's ``[B, T]`` batch continues each row's episode from the batch before;
    :meth:`update` returns the sums over the episodes that end inside the batch, as
    :func:`keys_rl.objectives.episode_stats` counts them for full-episode rollouts
    (success: any positive reward; steps of successful episodes; undiscounted return).

    Example:
        >>> from tensordict import TensorDict
        >>> tracker = EpisodeTracker(1)
        >>> batch = lambda done, reward: TensorDict({"next": {"done": torch.tensor([done])[..., None],
        ...     "reward": torch.tensor([reward])[..., None]}}, batch_size=[1, len(done)])
        >>> tracker.update(batch([False, False], [0.0, 0.0]))  # an episode still running
        {'episodes': 0, 'successes': 0, 'step_sum': 0, 'return_sum': 0.0}
        >>> tracker.update(batch([True, True], [1.0, 0.0]))  # it succeeds at step 3; the next fails at once
        {'episodes': 2, 'successes': 1, 'step_sum': 3, 'return_sum': 1.0}
    """

    def __init__(self, rows: int):
        self.steps = torch.zeros(rows, dtype=torch.long)
        self.ret = torch.zeros(rows)
        self.found = torch.zeros(rows, dtype=torch.bool)

    def state_dict(self) -> dict:
        """The running episodes' counters (for training snapshots)."""
        return {"steps": self.steps.clone(), "ret": self.ret.clone(), "found": self.found.clone()}

    def load_state_dict(self, state: dict) -> None:
        """Restores :meth:`state_dict`."""
        self.steps, self.ret, self.found = state["steps"].clone(), state["ret"].clone(), state["found"].clone()

    def update(self, batch) -> dict:
        done = batch.get(("next", K.DONE)).reshape(batch.shape).cpu()
        reward = batch.get(("next", K.REWARD)).reshape(batch.shape).float().cpu()
        out = {"episodes": 0, "successes": 0, "step_sum": 0, "return_sum": 0.0}
        for t in range(done.shape[1]):
            self.steps += 1
            self.ret += reward[:, t]
            self.found |= reward[:, t] > 0
            d = done[:, t]
            out["episodes"] += int(d.sum())
            out["successes"] += int((d & self.found).sum())
            out["step_sum"] += int(self.steps[d & self.found].sum())
            out["return_sum"] += float(self.ret[d].sum())
            self.steps[d], self.ret[d], self.found[d] = 0, 0.0, False
        return out


def save_critic(run_dir: Path, critic: nn.Module, algo_cfg) -> Path:
    """Writes ``<run_dir>/critic.pt`` (weights and the ``algo.critic`` config; loads with ``weights_only=True``)."""
    payload = {"format": CRITIC_FORMAT, "version": 1, "algo": str(algo_cfg.name), "critic": plain(algo_cfg.critic),
               "state_dict": critic.state_dict()}
    return atomic_torch_save(payload, Path(run_dir) / CRITIC_FILE)


def load_critic(path, actor: nn.Module) -> nn.Module:
    """The critic of ``save_critic``'s file, rebuilt on ``actor`` (with ``share_trunk``: the actor's own network)."""
    payload = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(payload, dict) or payload.get("format") != CRITIC_FORMAT:
        raise KeysRLError(f"{path} is not a keys_rl critic (written by algo=ppo|a2c as {CRITIC_FILE})")
    critic = build_critic(payload["critic"], actor)
    critic.load_state_dict(payload["state_dict"])
    return critic


def _check(cfg) -> None:
    ac = cfg.algo
    if cfg.agents != 1:
        raise ConfigError("agents", cfg.agents, f"1 with algo={ac.name} (stacked agents are REINFORCE's)",
                          "train the agents as a sweep: -m seed=0,1,2")
    if cfg.model.get("history"):
        raise ConfigError("model.history", True, f"false with algo={ac.name} (the critic reads the memoryless GCN "
                          "embedding, not the history features)", "model.history=false, or algo=reinforce")
    B = check_int(cfg.train.batch_size, "train.batch_size", fix="e.g. train.batch_size=64")
    frames = check_int(ac.frames_per_batch, "algo.frames_per_batch", fix=f"a multiple of train.batch_size={B}")
    if frames % B:
        raise ConfigError("algo.frames_per_batch", frames, f"a multiple of train.batch_size={B} (whole steps of "
                          "every row)", f"algo.frames_per_batch={B * max(1, frames // B)}")
    check_int(ac.epochs, "algo.epochs", fix="e.g. algo.epochs=4")
    check_int(ac.minibatch_size, "algo.minibatch_size", fix=f"at most algo.frames_per_batch={frames}")
    if ac.max_seconds is not None and not float(ac.max_seconds) > 0:
        raise ConfigError("algo.max_seconds", ac.max_seconds, "a positive number of seconds or null",
                          "e.g. algo.max_seconds=600")
    if not float(ac.lr) > 0:
        raise ConfigError("algo.lr", ac.lr, "a positive learning rate", "e.g. algo.lr=1e-3")


def _update(cfg, loss_fn, gae, optim, buffer, data) -> tuple[float, float, int]:
    """``algo.epochs`` passes over ``data``; returns the mean loss and entropy and the number of steps."""
    ac, params = cfg.algo, list(loss_fn.parameters())
    losses, entropies = [], []
    for _ in range(ac.epochs):
        with torch.no_grad():
            data = gae(data)
        buffer.empty()
        buffer.extend(data.reshape(-1))
        for batch in buffer:
            out = loss_fn(batch)
            loss = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
            if not torch.isfinite(loss):
                raise KeysRLError(f"the {ac.name} loss became {loss.item()}; stopped before the update. Fix: lower "
                                  "algo.lr or set algo.max_grad_norm, then rerun.")
            optim.zero_grad(set_to_none=True)
            loss.backward()
            if ac.max_grad_norm:
                torch.nn.utils.clip_grad_norm_(params, float(ac.max_grad_norm))
            optim.step()
            losses.append(loss.detach())
            entropies.append(out.get("entropy", torch.tensor(float("nan"))).detach())
    return float(torch.stack(losses).mean()), float(torch.stack(entropies).mean()), len(losses)


def _snapshot(run_dir: Path, parts: dict, loop: dict, curve: CurveWindow) -> None:
    """:func:`~keys_rl.store.resume.save_snapshot` at a batch boundary, with the loop's running episodes in ``extra``.

    Beyond REINFORCE's fields (whose every update starts from a full reset), a batch ends
    with episodes mid-way: the env's per-row state, its random-action
    generators, the collector's carrier (every row's last observation, which TorchRL's
    ``Collector.state_dict`` leaves out) and the per-row episode counters of the tracker.
    ``torch.save`` keeps the broadcast views of a fixed layout as views.
    """
    env, collector = getattr(parts["env"], "base_env", parts["env"]), parts["collector"]
    progress = {k: v for k, v in collector.state_dict().items() if k != "policy_state_dict"}  # the actor is saved
    running = {"state": env._state.to_dict(), "row_bank": env._row_bank,  # start poses: save_snapshot's own
               "action_rng": env._action_leaf.generator.get_state(), "carrier": collector._carrier.to_dict(),
               "collector": progress}
    curves, windows = curve.state()
    save_snapshot(run_dir, actor=parts["actor"], optim=parts["optim"], loss_fn=parts["loss_fn"], schedule=None,
                  env=env, update=loop["updates"], done_eps=loop["done_eps"], curve=curves[0], window=windows[0],
                  config=parts["config"], extra={"loop": dict(loop), "critic": parts["critic"].state_dict(),
                                                 "tracker": parts["tracker"].state_dict(), "running": running})


def _resume(run_dir: Path, parts: dict) -> dict | None:
    """Restores :func:`_snapshot`'s ``resume.pt`` if the same config wrote it; returns the loop state or None."""
    env, collector = getattr(parts["env"], "base_env", parts["env"]), parts["collector"]
    state = load_snapshot(run_dir, actor=parts["actor"], optim=parts["optim"], loss_fn=parts["loss_fn"],
                          schedule=None, env=env, accept=lambda old: not config_diff(old, parts["config"]))
    if state is None:
        return None
    extra, rows = state["extra"], env.batch_size
    parts["critic"].load_state_dict(extra["critic"])
    parts["tracker"].load_state_dict(extra["tracker"])
    running = extra["running"]
    env._state = TensorDict(running["state"], batch_size=rows, device=env.device)
    env._row_bank = running["row_bank"].to(env.device)
    env._action_leaf.generator.set_state(running["action_rng"])
    collector.load_state_dict(running["collector"], strict=False)
    collector._carrier = TensorDict(running["carrier"], batch_size=rows, device=env.device)
    env._action_leaf.update_mask(collector._carrier.get(K.ACTION_MASK))
    return {**state, "loop": extra["loop"]}


def train_actor_critic(cfg, run_dir: Path, threads: int, compute: Compute) -> dict:
    """Trains ``cfg.algo`` (ppo or a2c) on one environment; returns what :mod:`keys_rl.train` finishes the run with.

    Args:
        cfg: the composed ``conf/config.yaml`` with ``algo=ppo`` or ``algo=a2c``.
        run_dir: the run directory (``critic.pt`` is written there; the caller writes the rest).
        threads: the torch threads the process runs with (recorded).
        compute: the run's compute mode (:class:`~keys_rl.compute.Compute`): the actor's form and the device.

    Returns:
        ``{"actor", "critic", "ontology", "curve", "info"}``: ``info`` holds the same
        fields as REINFORCE's ``metrics.json["training"]`` plus ``algo`` and ``frames``.
    """
    _check(cfg)
    ac, tc, device = cfg.algo, cfg.train, compute.torch_device
    B = tc.batch_size
    torch.manual_seed(cfg.seed)
    env = make_env(cfg.env, "train", batch_size=B, seed=cfg.seed, device=device)
    actor = build_actor(cfg.model, cfg.vocab, env.ontology, compute).to(device)
    path = resolve_pretrained(cfg)
    if path is not None:
        load_weights(actor, path, model_cfg=cfg.model, vocab_cfg=cfg.vocab, ontology=env.ontology)
    critic = build_critic(ac.critic, actor).to(device)
    loss_fn, gae = build_objective(ac, actor, critic)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=float(ac.lr))
    collector = Collector(env, actor, frames_per_batch=ac.frames_per_batch, total_frames=-1, device=device,
                          exploration_type=ExplorationType.RANDOM, auto_register_policy_transforms=False)
    buffer = ReplayBuffer(storage=LazyTensorStorage(ac.frames_per_batch, device=device),
                          sampler=SamplerWithoutReplacement(), batch_size=min(ac.minibatch_size, ac.frames_per_batch))
    logger, curve, tracker = make_logger(cfg.log, run_dir), CurveWindow(cfg.log.every, 1), EpisodeTracker(B)
    parts = {"actor": actor, "critic": critic, "optim": optim, "loss_fn": loss_fn, "env": env, "collector": collector,
             "tracker": tracker, "config": OmegaConf.to_container(cfg, resolve=True)}
    loop = {"done_eps": 0, "frames": 0, "updates": 0, "seconds": 0.0}  # seconds: the loop's, before this process
    if cfg.resume and (state := _resume(run_dir, parts)) is not None:
        curve, loop = CurveWindow(cfg.log.every, 1, ([state["curve"]], [state["window"]])), state["loop"]
        print(f"resumed {run_dir} at episode {loop['done_eps']}", flush=True)
    resumed_at, before, every = loop["done_eps"], loop["seconds"], tc.snapshot_every
    t0 = time.perf_counter()
    with set_exploration_type(ExplorationType.RANDOM):
        for data in collector:
            loop["frames"] += data.numel()
            stats = tracker.update(data)
            loss, entropy, steps = _update(cfg, loss_fn, gae, optim, buffer, data)
            loop["updates"] += steps
            done_eps = loop["done_eps"] = loop["done_eps"] + stats["episodes"]
            loop["seconds"] = before + time.perf_counter() - t0
            last = done_eps >= tc.episodes or (ac.max_seconds is not None and loop["seconds"] >= float(ac.max_seconds))
            if stats["episodes"]:
                point = curve.add(0, episodes=done_eps, batch=stats["episodes"], successes=stats["successes"],
                                  step_sum=stats["step_sum"], ret=stats["return_sum"] / stats["episodes"],
                                  loss=loss, entropy=entropy, last=last)
                if point is not None and logger is not None:
                    for key in CURVE_KEYS:
                        logger.log_scalar(key, point[key], step=done_eps)
            if last:
                break
            if every and done_eps // every > (done_eps - stats["episodes"]) // every:
                _snapshot(run_dir, parts, loop, curve)
    seconds = time.perf_counter() - t0
    collector.shutdown()
    save_critic(run_dir, critic, ac)
    info = {"algo": ac.name, "episodes": done_eps, "frames": loop["frames"], "updates": loop["updates"],
            "batch_size": B, "threads": threads, "seconds": seconds,
            "episodes_per_second": (done_eps - resumed_at) / seconds, "resumed_at": resumed_at,
            "pretrained": None if path is None else str(path),
            "final_window": curve.curves[0][-1] if curve.curves[0] else None,
            "fresh_layouts": bool(cfg.env.fresh_layouts)}
    return {"actor": actor, "critic": critic, "ontology": env.ontology, "curve": curve.curves[0], "info": info}
