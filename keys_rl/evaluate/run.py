"""``python -m keys_rl.evaluate``: a policy on one evaluation set, the metrics written to ``metrics.json``.

The protocol and its metrics (success, steps, path length, SPL) are those of
:mod:`keys_rl.evaluate.episodes`; this module builds what they run on. :func:`evaluate` turns a
baseline name, a checkpoint path or a module into a policy (:func:`resolve_policy`),
builds the env of an ``env`` config for one evaluation set, plays the episodes and
returns :func:`~keys_rl.evaluate.episodes.summarize`'s metrics. :func:`main` is the Hydra entry
point: build (process settings, seed), evaluate, finish (``metrics.json`` and a table).

Command line::

    python -m keys_rl.evaluate policy=oracle env=paper eval.episodes=10000 eval.env_set=unseen_env
    python -m keys_rl.evaluate policy=oracle eval.path=false                   # success and steps only
    python -m keys_rl.evaluate policy=oracle eval.map=examples/apartment.json  # on a map file

``policy`` is a baseline name (:data:`keys_rl.baselines.BASELINES`) or the path of a
policy checkpoint file. ``eval.path`` (default true) starts every episode at a random pose
and adds the path metrics; ``eval.path=false`` turns them off. ``eval.map`` replaces the
generated layouts by one map file (:mod:`keys_rl.world.maps`; every environment id of the
set keeps its hidden spawn model ``P``, on that map; with path metrics on a pose graph in pieces, on its
largest piece, with a note: :mod:`keys_rl.world.maps.pieces`). Landmark classes the ontology lacks
(a ``lamp``) are kept as extra classes (``eval.allow_extra_classes``, default true; a note
names them): never spawn sites, so the oracles score them 0, and a learned policy reads
their word vectors from its checkpoint's vocabulary. The summary is printed and written
to ``metrics.json`` in the Hydra run directory (``outputs/evaluate/<date>/<time>/``).

**Another ontology** (``env.ontology=mine.yaml``, e.g. new unseen targets and furniture;
docs/ontologies.md): a learned policy's class table is rebuilt by class name
(:func:`~keys_rl.store.checkpoint.match_policy_classes`): classes the checkpoint knows keep their
stored vectors, new ones get vectors from its vocabulary (``eval.vectors=FILE`` if its vector
file moved), and only classes it cannot embed are refused. ``metrics.json`` lists the new
ones under ``new_classes`` and a note names them.

Example:
    >>> from omegaconf import OmegaConf
    >>> from keys_rl.baselines import make_baseline
    >>> cfg = OmegaConf.load("conf/env/paper.yaml")
    >>> m = evaluate(make_baseline("oracle"), cfg, "train", 20, seed=0, batch_size=20, progress=False)
    >>> m["episodes"], m["success_rate"] > 0.9
    (20, True)
"""

from __future__ import annotations

import json
from functools import partial
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import OmegaConf
from tensordict.nn import ProbabilisticTensorDictSequential

from keys_rl import keys as K
from keys_rl.baselines import BASELINES, make_baseline
from keys_rl.store.checkpoint import load_policy, match_policy_classes
from keys_rl.cli import check_overrides, run_cli
from keys_rl.conf import CONF_DIR
from keys_rl.envs import make_env
from keys_rl.errors import ConfigError, KeysRLError, check_int
from keys_rl.evaluate.episodes import extra_class_note, format_class_table, new_class_note, run_episodes, summarize
from keys_rl.store.jsonio import plain
from keys_rl.store.result_cache import cached_result
from keys_rl.nn import POLICY_NETS, EpisodeParamsCache, reads_history
from keys_rl.compute import Compute
from keys_rl.config_keys import VOLATILE
from keys_rl.world import SemanticMap, as_ontology, load_map
from keys_rl.world.maps.pieces import path_piece, piece_note

__all__ = ["baseline_spec", "episode_cached", "evaluate", "evaluate_run", "load_policy_checkpoint", "main",
           "needs_privileged", "resolve_policy"]


def load_policy_checkpoint(path, device="cpu", ontology=None, vectors=None, compute: Compute | None = None):
    """Loads a learned policy from a checkpoint file (:func:`keys_rl.store.checkpoint.load_policy`).

    Args:
        path: the checkpoint file.
        device: where to put the policy.
        ontology: if given, the policy's class table is rebuilt for its classes by name
            (:func:`~keys_rl.store.checkpoint.match_policy_classes`; new classes need word vectors).
        vectors: the vector file the checkpoint was trained with, if it moved (only classes
            new to the checkpoint read it).
        compute: the form of the rebuilt network and sampler (default ``fastest``).
    """
    return _with_ontology(load_policy(path, device=device, compute=compute), ontology, vectors)


def resolve_policy(policy, *, seed: int = 0, device="cpu", ontology=None, vectors=None, world=None,
                   compute: Compute | None = None):
    """A policy module from a baseline name, a checkpoint path, or a module (returned as is).

    A learned policy (from a checkpoint or passed in) gets its class table matched to ``ontology`` by name,
    once (:func:`load_policy_checkpoint`, with ``vectors``); ``ontology`` with ``world`` (the env's world
    config) goes to :func:`~keys_rl.baselines.make_baseline` (``oracle_prior``).

    Returns:
        ``(module, name)``.
    """
    if not isinstance(policy, (str, Path)):
        return _with_ontology(policy, ontology, vectors), getattr(policy, "name", None) or type(policy).__name__
    text = str(policy)
    if text in BASELINES:
        return make_baseline(text, seed=seed, ontology=ontology, world=world), text
    path = Path(text).expanduser()
    if path.is_file():
        return load_policy_checkpoint(path, device, ontology, vectors, compute), text
    if path.suffix or "/" in text or "\\" in text:
        raise ConfigError("policy", text, "a baseline name or the path of an existing checkpoint file",
                          f"no file {path.resolve()} exists; check the path")
    make_baseline(text)  # raises the ConfigError naming the closest baseline
    raise AssertionError("unreachable")


def episode_cached(policy, compute: Compute | None = None):
    """A learned policy actor (one of :data:`~keys_rl.nn.POLICY_NETS` inside) wrapped in
    :class:`~keys_rl.nn.EpisodeParamsCache` (logits once per episode: same actions, about
    ``steps`` times less network work) where ``compute.reuse_logits`` (default: yes); other policies (a
    ``QValueActor`` on such a network too), and every policy under ``compute=reference``, as they are."""
    if isinstance(policy, EpisodeParamsCache) or not any(isinstance(m, POLICY_NETS) for m in policy.modules()):
        return policy
    if not isinstance(policy, ProbabilisticTensorDictSequential):  # no distribution to cache
        return policy
    if compute is not None and not compute.reuse_logits:  # compute=reference: the network at every step
        return policy
    if reads_history(policy):  # its logits change within an episode: nothing to cache
        return policy
    return EpisodeParamsCache(policy)


def needs_privileged(policy) -> tuple[str, ...] | bool:
    """The privileged keys ``policy`` reads (``oracle_prob`` / ``oracle_paper``; True, all of them,
    when it does not declare ``in_keys``), for ``SemanticMapEnv(privileged=...)``. The privileged
    scores cost compute but no randomness, so episodes are the same either way."""
    in_keys = getattr(policy, "in_keys", None)
    if in_keys is None:
        return True
    flat = {k if isinstance(k, str) else k[-1] for k in in_keys}
    return tuple(k for k in K.PRIVILEGED_KEYS if k in flat)


def evaluate(policy, env_cfg, env_set: str = "train", episodes: int = 1000, *, seed: int = 0,
             batch_size: int = 1000, compute: Compute | None = None, fresh_layouts: bool | None = None,
             progress: bool = True,
             deterministic: bool = False, policy_name: str | None = None, path: bool = True,
             map=None, allow_extra_classes: bool = True, vectors=None) -> dict:
    """Evaluates ``policy`` on one evaluation set; returns :func:`~keys_rl.evaluate.episodes.summarize`'s metrics.

    Args:
        policy: a TensorDict module writing ``action``, a baseline name, or a checkpoint path.
        env_cfg: an ``env`` config node (``conf/env/*.yaml``), see :func:`keys_rl.envs.make_env`.
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"``.
        episodes: number of episodes.
        seed: seed of the env's generator, of a baseline built from a name, and of torch's global generator
            (seeded just before the episodes, after the policy is built: a sampling actor draws its goals from it).
        batch_size: parallel episodes per wave (capped at ``episodes``).
        compute: the compute mode (:class:`~keys_rl.compute.Compute`: the device, and the forms of a policy
            loaded from a checkpoint; default ``fastest`` on the CPU).
        fresh_layouts: ``None`` keeps ``env_cfg.fresh_layouts``.
        progress: tqdm progress bar.
        deterministic: act with the policy distribution's mode.
        policy_name: name reported in the metrics (default: the baseline name or class name).
        path: also measure travelled path length and SPL (:mod:`keys_rl.evaluate.episodes`); episodes start
            at ``env_cfg.start_pose`` if set, else at a uniformly random pose.
        map: play on this map instead of the generated layouts: a
            :class:`~keys_rl.world.maps.SemanticMap` or a map file path; the env set's ids
            still pick the hidden spawn models.
        allow_extra_classes: keep the map's landmark classes that the ontology lacks (never
            spawn sites; a learned policy gets their word vectors); False refuses such a map.
        vectors: the word-vector file a checkpoint was trained with, if it moved (classes new to
            the checkpoint read their vectors from it; default: the path stored in the checkpoint).

    Returns:
        The metrics dict, plus ``seed``, ``batch_size``, ``deterministic``, ``budget``,
        ``mask_visited`` and ``env_id`` (the training id of ``env_cfg``); with ``path`` or
        ``map`` also ``path``, ``start_pose`` and ``map`` (the map's source, or None); with ``map``
        also ``extra_classes`` (the map's classes outside the ontology) and, where paths were measured on a
        map in pieces, ``map_piece`` (the piece played: :mod:`keys_rl.world.maps.pieces`); for a learned policy that met
        classes its checkpoint did not know (embedded with its vocabulary) ``new_classes``.
    """
    # ------------------------------------------------------------------ build
    compute = Compute() if compute is None else compute
    device = compute.torch_device
    onto = as_ontology(env_cfg["ontology"])
    module, name = resolve_policy(policy, seed=seed, device=device, ontology=onto, vectors=vectors,
                                  world=env_cfg["world"], compute=compute)
    env, smap = _eval_env(env_cfg, env_set, module, episodes, seed=seed, batch_size=batch_size, device=device,
                          fresh_layouts=fresh_layouts, path=path, map_=map, allow_extra_classes=allow_extra_classes)
    if smap is not None and smap.extra_classes:
        module = _with_classes(module, smap.classes, vectors, f"map {smap.source!r} (landmark classes outside the "
                               f"ontology: {list(smap.extra_classes)})")
    if hasattr(module, "to"):
        module = module.to(device)
    # ------------------------------------------------------------------ play
    torch.manual_seed(seed)  # a sampling actor's goals: the same for a checkpoint and the actor in memory
    results = run_episodes(env, episode_cached(module, compute), episodes, progress=progress,
                           deterministic=deterministic)
    # ------------------------------------------------------------------ finish
    extra = {"seed": seed, "batch_size": env.batch_size[0], "deterministic": deterministic,
             "budget": env.budget, "mask_visited": env.mask_visited, "env_id": env_cfg["id"]}
    if path or map is not None:
        extra.update({"path": path, "start_pose": env.start_pose, "map": None if smap is None else smap.source})
    if smap is not None:
        extra["extra_classes"] = list(smap.extra_classes)
        if "piece" in smap.meta:
            extra["map_piece"] = smap.meta["piece"]
    if getattr(module, "new_classes", ()):
        extra["new_classes"] = list(module.new_classes)
    return summarize(results, env.ontology, policy_name or name, env_set, extra)


def evaluate_run(cfg, actor, name: str, baseline_cache: dict) -> dict:
    """A trained run's evaluation: the learned policy on every ``eval.env_sets`` of a training config,
    and the ``eval.baselines`` on the same episodes, with ``steps_ratio_to_<baseline>`` for each.

    ``baseline_cache`` (a dict, shared by the agents of a stack) holds the baselines' results per
    (baseline, env set, env id); with ``eval.baseline_cache`` (a folder) they are also shared between
    the jobs of a sweep (:func:`keys_rl.store.result_cache.cached_result`).
    """
    ev, compute = cfg.eval, Compute.from_config(cfg.compute)
    metrics: dict = {}
    actor.eval()
    for env_set in ev.env_sets:
        torch.manual_seed(ev.seed)
        metrics[env_set] = evaluate(actor, cfg.env, env_set, ev.episodes, seed=ev.seed, batch_size=ev.batch_size,
                                    compute=compute, progress=ev.progress, policy_name=name)
    metrics["baselines"] = {}
    for baseline in ev.baselines or []:
        metrics["baselines"][baseline] = {}
        for env_set in ev.env_sets:
            key = (baseline, env_set, int(cfg.env.id))  # agents of a stack differ only in seed and env id
            if key not in baseline_cache:  # also across the jobs of a sweep with eval.baseline_cache (a folder)
                torch.manual_seed(ev.seed)
                baseline_cache[key] = cached_result(ev.get("baseline_cache"), baseline_spec(cfg, baseline, env_set), partial(
                    evaluate, baseline, cfg.env, env_set, ev.episodes, seed=ev.seed, batch_size=ev.batch_size,
                    compute=compute, progress=False))
            metrics["baselines"][baseline][env_set] = baseline_cache[key]
    for baseline, per_set in metrics["baselines"].items():  # steps_ratio_to_oracle, steps_ratio_to_oracle_prior, ...
        metrics[f"steps_ratio_to_{baseline}"] = {
            s: metrics[s]["steps_to_target"] / per_set[s]["steps_to_target"] for s in ev.env_sets
        }
    return metrics


def baseline_spec(cfg, baseline: str, env_set: str) -> dict:
    """What a baseline's evaluation result depends on besides the code: its key in ``eval.baseline_cache``.

    The env config without the settings that change no result (:data:`~keys_rl.config_keys.VOLATILE`,
    e.g. ``env.cache_dir``, a folder: jobs with their caches elsewhere share an entry), the evaluation
    set, ``eval.episodes``, ``eval.seed``, ``eval.batch_size`` and the device.

    Example:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"env": {"id": 0, "cache_dir": "/tmp/a"}, "compute": {"device": "cpu"},
        ...                         "eval": {"episodes": 10, "seed": 0, "batch_size": 10}})
        >>> baseline_spec(cfg, "oracle", "train")["env"]
        {'id': 0}
    """
    env = {k: v for k, v in plain(cfg.env).items() if f"env.{k}" not in VOLATILE}
    return {"baseline": baseline, "env": env, "env_set": env_set, "episodes": cfg.eval.episodes, "seed": cfg.eval.seed,
            "batch_size": cfg.eval.batch_size, "device": str(Compute.from_config(cfg.compute).torch_device)}


def _eval_env(env_cfg, env_set: str, module, episodes: int, *, seed: int, batch_size: int, device, fresh_layouts,
              path: bool, map_, allow_extra_classes: bool):
    """``(env, map or None)``: the env :func:`evaluate` plays ``module`` in, after checking its arguments."""
    check_int(batch_size, "eval.batch_size", fix="e.g. eval.batch_size=1000")
    check_int(episodes, "eval.episodes", fix="e.g. eval.episodes=1000")
    if not isinstance(path, bool):
        raise ConfigError("eval.path", path, "true or false")
    path_kw = {}
    if path:
        start = env_cfg.get("start_pose") if hasattr(env_cfg, "get") else None
        path_kw = {"start_pose": "random" if start is None else start, "track_path": True}
    layouts, smap = None, None
    env_cfg = _trained_history_settings(module, env_cfg)
    if map_ is not None:
        smap = _load_eval_map(map_, env_cfg["ontology"], allow_extra_classes)
        if path or _measures_paths(env_cfg, module):  # path lengths need one piece of the pose graph
            smap = path_piece(smap)
            if piece_note(smap):
                print(piece_note(smap), flush=True)
        layouts = smap.to_layout()
        if fresh_layouts:
            raise ConfigError("eval.fresh_layouts", fresh_layouts,
                              "null or false with eval.map (a map is one fixed layout)",
                              "drop eval.fresh_layouts or eval.map")
        fresh_layouts = False
    env = make_env(env_cfg, env_set, batch_size=min(batch_size, episodes), seed=seed, device=device,
                   privileged=needs_privileged(module), fresh_layouts=fresh_layouts, layouts=layouts, **path_kw,
                   history=True if reads_history(module) else None)
    return env, smap


HISTORY_ENV_KEYS = ("history_distance", "history_window")  # what a history policy was trained to observe


def _measures_paths(env_cfg, module) -> bool:
    """Whether the env of ``env_cfg`` measures paths without ``eval.path`` (a start pose, travel costs, or the
    history's distance column: ``+experiment=travel``)."""
    history = bool(env_cfg.get("history")) or reads_history(module)
    return (env_cfg.get("start_pose") is not None or bool(env_cfg.get("travel_cost"))
            or (history and bool(env_cfg.get("history_distance"))))


def _trained_history_settings(module, env_cfg):
    """``env_cfg`` with the history columns a history checkpoint was trained with (``env.history_distance``,
    ``env.history_window`` of its stored config), so that it observes what it learned from; a note says so
    when they differ from the given config."""
    trained = ((getattr(module, "checkpoint", None) or {}).get("config") or {}).get("env") or {}
    if not reads_history(module):
        return env_cfg
    changed = {k: trained[k] for k in HISTORY_ENV_KEYS if k in trained and env_cfg.get(k) != trained[k]}
    if not changed:
        return env_cfg
    print("note: the policy was trained with " + ", ".join(f"env.{k}={v}" for k, v in changed.items())
          + "; evaluating with the same history columns", flush=True)
    return OmegaConf.merge(env_cfg, changed)


def _load_eval_map(map_, ontology, allow_extra_classes: bool) -> SemanticMap:
    if not isinstance(allow_extra_classes, bool):
        raise ConfigError("eval.allow_extra_classes", allow_extra_classes, "true or false")
    if isinstance(map_, SemanticMap):
        smap = map_
    else:  # (the word vectors of extra classes are the policy's business: _with_map_classes)
        smap = load_map(str(map_), ontology, vocab=False, allow_extra_classes=True)
    if smap.extra_classes and not allow_extra_classes:
        raise ConfigError("eval.allow_extra_classes", False, "true for a map with landmark classes outside the "
                          f"ontology (map {smap.source!r} has {list(smap.extra_classes)})",
                          "drop eval.allow_extra_classes=false (they are kept, never spawn sites), or rename those "
                          "landmarks' classes in the map to ontology classes")
    return smap


def _with_ontology(module, ontology, vectors):
    """:func:`_with_classes` for the classes of ``ontology`` (``module`` as is when ``ontology`` is None)."""
    if ontology is None:
        return module
    onto = as_ontology(ontology)
    return _with_classes(module, onto.classes, vectors, f"ontology {onto.name!r}")


def _with_classes(module, classes, vectors, what: str):
    """``module``, or for a learned policy a copy whose class table is matched to ``classes`` by name
    (:func:`~keys_rl.store.checkpoint.match_policy_classes`); an error says that ``what`` brought the new classes."""
    try:
        return match_policy_classes(module, classes, None if vectors is None else {"path": vectors})
    except KeysRLError as err:
        raise KeysRLError(f"{what} has classes the policy's checkpoint does not know, which it reads as word "
                          f"vectors: {err}") from None


@hydra.main(version_base=None, config_path=str(CONF_DIR), config_name="evaluate")
@run_cli
def main(cfg) -> dict:
    """``python -m keys_rl.evaluate`` (``conf/evaluate.yaml``): evaluate ``cfg.policy``, write ``metrics.json``."""
    # ------------------------------------------------------------------ build
    compute = Compute.from_config(cfg.compute)
    compute.configure_process(cfg)
    torch.manual_seed(cfg.seed)
    e = cfg.eval
    # ------------------------------------------------------------------ evaluate
    metrics = evaluate(
        cfg.policy, cfg.env, e.env_set, e.episodes, seed=cfg.seed, batch_size=e.batch_size, compute=compute,
        fresh_layouts=e.fresh_layouts, progress=e.progress, deterministic=e.deterministic,
        path=e.path, map=e.map, allow_extra_classes=e.allow_extra_classes, vectors=e.vectors,
    )
    # ------------------------------------------------------------------ finish
    metrics["config"] = OmegaConf.to_container(cfg, resolve=True)
    path = Path(HydraConfig.get().runtime.output_dir) / "metrics.json"
    path.write_text(json.dumps(plain(metrics), indent=2) + "\n")
    for note in (extra_class_note(metrics), new_class_note(metrics)):
        if note:
            print(note)
    print(format_class_table(metrics))
    print(f"metrics: {path}")
    return metrics


def hydra_entry():
    """``python -m keys_rl.evaluate``: the overrides checked first (a typo in a key: did-you-mean, exit 2)."""
    check_overrides("evaluate")
    main()
