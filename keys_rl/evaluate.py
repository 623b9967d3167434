"""The evaluation protocol: run a policy for ``N`` episodes, report success and steps.

Protocol. Episodes run in *waves*: every wave resets all ``B`` rows of the env at once
(no partial resets) and steps until every row is done; a row's statistics are taken at
its first ``done``. The env's random generator is therefore consumed the same way
whatever the policy does, so for one env seed every policy plays exactly the same maps,
targets and target spawns — the comparison between policies is paired. Policies sample
their goals (``ExplorationType.RANDOM``, as the paper samples goals from the policy)
unless ``deterministic=True`` (the distribution's mode).

Metrics (the paper's "Performance Metrics"):

* ``success_rate``: fraction of episodes that find the target within the budget;
  ``success_std`` its per-episode standard deviation (the paper's ``0.33 ± 0.47``);
* ``steps_to_target``: mean number of goals of the *successful* episodes, and
  ``steps_std``;
* ``per_class``: the same per target class; ``per_env``: per environment id.

Command line::

    python -m keys_rl.evaluate policy=oracle env=paper eval.episodes=10000 eval.env_set=unseen_env

``policy`` is a baseline name (:data:`keys_rl.baselines.BASELINES`) or the path of a
policy checkpoint file. The summary is printed and written to ``metrics.json`` in the
Hydra run directory (``outputs/evaluate/<date>/<time>/``).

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
import math
import sys
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from keys_rl import keys as K
from keys_rl.baselines import BASELINES, make_baseline
from keys_rl.errors import ConfigError, KeysRLError

__all__ = [
    "evaluate", "format_summary", "load_policy_checkpoint", "needs_privileged", "resolve_policy", "run_episodes",
    "summarize",
]

#: fields of :func:`run_episodes`' result, each a tensor of shape ``[n]``
RESULT_FIELDS = ("success", "steps", "target", "env_id")


def run_episodes(env, policy, episodes: int, progress: bool = True, *, deterministic: bool = False) -> dict:
    """Plays ``episodes`` episodes of ``policy`` in waves of full resets.

    Args:
        env: a :class:`~keys_rl.envs.SemanticMapEnv` (any batch size ``B``), built with
            ``privileged=True`` if the policy is an oracle.
        policy: a TensorDict module that reads observations and writes ``action``.
        episodes: number of episodes ``n``; ``ceil(n / B)`` waves run and the rows of the
            last wave beyond ``n`` are dropped.
        progress: show a tqdm progress bar over episodes.
        deterministic: act with the mode of a learned policy's distribution instead of
            sampling (no effect on the baselines).

    Returns:
        A dict of CPU tensors: ``success [n]`` bool, ``steps [n]`` int64 (goals used until
        success, else until the episode ended), ``target [n]`` int64 (class id),
        ``env_id [n]`` int64 (environment id of the episode), and ``fresh_layouts``
        (0-d bool).

    Shapes:
        - each wave: ``env.reset()`` -> ``[B]`` observations; ``env.step`` until all done.
    """
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError("eval.episodes", episodes, "a positive integer", "e.g. eval.episodes=1000")
    B = env.batch_size[0]
    max_steps = getattr(env, "budget", None)
    limit = (max_steps if max_steps is not None else 10_000) + 1
    out = {f: [] for f in RESULT_FIELDS}
    from tqdm.auto import tqdm

    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = tqdm(total=episodes, disable=not progress, desc="episodes", unit="ep", leave=False)
    done_eps = 0
    with torch.no_grad(), set_exploration_type(mode):
        while done_eps < episodes:
            td = env.reset()
            env_id = env.current_env_ids.clone() if hasattr(env, "current_env_ids") else torch.full((B,), -1)
            target = td.get(K.TARGET).clone()
            finished = torch.zeros(B, dtype=torch.bool, device=td.device)
            success = torch.zeros_like(finished)
            steps = torch.zeros(B, dtype=torch.long, device=td.device)
            for _ in range(limit):
                td = env.step(policy(td))
                nxt: TensorDictBase = td.get("next")
                done = nxt.get(K.DONE).reshape(B)
                new = done & ~finished
                success = torch.where(new, nxt.get(K.TERMINATED).reshape(B), success)
                steps = torch.where(new, nxt.get(K.STEP_COUNT).reshape(B), steps)
                finished = finished | done
                if finished.all():
                    break
                td = nxt
            else:
                raise RuntimeError(f"episodes did not end within {limit} steps (budget {max_steps})")
            take = min(B, episodes - done_eps)
            for name, value in zip(RESULT_FIELDS, (success, steps, target, env_id)):
                out[name].append(value[:take].cpu())
            done_eps += take
            bar.update(take)
    bar.close()
    results = {name: torch.cat(values) for name, values in out.items()}
    results["fresh_layouts"] = torch.tensor(bool(getattr(env, "fresh_layouts", False)))
    return results


def _stats(success: torch.Tensor, steps: torch.Tensor) -> dict:
    n = success.numel()
    s = success.double()
    ok = steps[success].double()
    nan = float("nan")
    return {
        "episodes": n,
        "success_rate": s.mean().item() if n else nan,
        "success_std": s.std(correction=0).item() if n else nan,
        "success_sem": (s.std(correction=0) / math.sqrt(n)).item() if n else nan,
        "steps_to_target": ok.mean().item() if ok.numel() else nan,
        "steps_std": ok.std(correction=0).item() if ok.numel() else nan,
        "steps_sem": (ok.std(correction=0) / math.sqrt(ok.numel())).item() if ok.numel() else nan,
    }


def summarize(results: dict, ontology, policy_name: str, env_set: str, extra: dict | None = None) -> dict:
    """Aggregates :func:`run_episodes` results into the metrics of ``metrics.json``.

    Args:
        results: ``success``, ``steps``, ``target``, ``env_id`` tensors of shape ``[n]``
            (optionally ``fresh_layouts``).
        ontology: the :class:`~keys_rl.ontology.Ontology` whose class ids ``target`` uses.
        policy_name: name to report (a baseline name or a checkpoint path).
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"``.
        extra: more fields to merge in (they override computed ones).

    Returns:
        A JSON-serialisable dict with ``policy``, ``env_set``, ``episodes``,
        ``success_rate``, ``success_std``, ``success_sem``, ``steps_to_target`` (mean over
        successful episodes; NaN if none), ``steps_std``, ``steps_sem``, ``per_class``
        ``{class: {success_rate, steps_to_target, episodes, ...}}`` (classes in
        ontology order, only those that occurred), ``per_env`` ``{id: {...}}``,
        ``fresh_layouts`` and ``env_ids`` (sorted ids that occurred).

    Example:
        >>> import torch
        >>> from keys_rl.ontology import Ontology
        >>> onto = Ontology.load("paper"); keys = onto.class_id("keys")
        >>> r = {"success": torch.tensor([True, False]), "steps": torch.tensor([3, 10]),
        ...      "target": torch.tensor([keys, keys]), "env_id": torch.tensor([0, 0])}
        >>> m = summarize(r, onto, "random", "train")
        >>> m["success_rate"], m["steps_to_target"], m["per_class"]["keys"]["episodes"]
        (0.5, 3.0, 2)
    """
    success = results["success"].bool().cpu()
    steps = results["steps"].long().cpu()
    target = results["target"].long().cpu()
    env_id = results["env_id"].long().cpu()
    per_class = {}
    for cid in sorted(set(target.tolist())):
        sel = target == cid
        name = ontology.classes[cid] if 0 <= cid < len(ontology.classes) else str(cid)
        per_class[name] = _stats(success[sel], steps[sel])
    per_env = {}
    for eid in sorted(set(env_id.tolist())):
        sel = env_id == eid
        per_env[str(eid)] = _stats(success[sel], steps[sel])
    fresh = results.get("fresh_layouts")
    summary = {
        "policy": str(policy_name),
        "env_set": env_set,
        **_stats(success, steps),
        "per_class": per_class,
        "per_env": per_env,
        "fresh_layouts": None if fresh is None else bool(fresh),
        "env_ids": sorted(set(env_id.tolist())),
    }
    if extra:
        summary.update(extra)
    return summary


def load_policy_checkpoint(path, device="cpu", ontology=None):
    """Loads a learned policy from a checkpoint file (via ``keys_rl.checkpoint.load_policy``).

    Args:
        path: the checkpoint file.
        device: where to put the policy.
        ontology: if given, the checkpoint's classes must be this ontology's.

    Raises:
        KeysRLError: when ``keys_rl.checkpoint`` is not available in this installation.
    """
    try:
        from keys_rl.checkpoint import load_policy
    except ImportError as err:
        raise KeysRLError(
            f"policy={str(path)!r} is a file, so it was read as a learned-policy checkpoint, but "
            f"keys_rl.checkpoint.load_policy cannot be imported ({err}). Use a baseline "
            f"(policy=<{'|'.join(BASELINES)}>) or a keys_rl version that ships keys_rl/checkpoint.py."
        ) from None
    kwargs = {} if ontology is None else {"ontology": ontology}
    return load_policy(path, device=device, **kwargs)


def resolve_policy(policy, *, seed: int = 0, device="cpu", ontology=None):
    """A policy module from a baseline name, a checkpoint path, or a module (returned as is).

    ``ontology`` is handed to :func:`load_policy_checkpoint` for its compatibility check.

    Returns:
        ``(module, name)``.
    """
    if not isinstance(policy, (str, Path)):
        return policy, getattr(policy, "name", None) or type(policy).__name__
    text = str(policy)
    if text in BASELINES:
        return make_baseline(text, seed=seed), text
    path = Path(text).expanduser()
    if path.is_file():
        return load_policy_checkpoint(path, device, ontology), text
    if path.suffix or "/" in text or "\\" in text:
        raise ConfigError("policy", text, "a baseline name or the path of an existing checkpoint file",
                          f"no file {path.resolve()} exists; check the path")
    make_baseline(text)  # raises the ConfigError naming the closest baseline
    raise AssertionError("unreachable")


def needs_privileged(policy) -> bool:
    """Whether ``policy`` reads ``oracle_prob`` / ``oracle_paper`` (True when it does not declare
    ``in_keys``). The privileged scores cost compute but no randomness, so episodes are the same
    either way."""
    in_keys = getattr(policy, "in_keys", None)
    if in_keys is None:
        return True
    flat = {k if isinstance(k, str) else k[-1] for k in in_keys}
    return bool(flat & set(K.PRIVILEGED_KEYS))


def evaluate(policy, env_cfg, env_set: str = "train", episodes: int = 1000, *, seed: int = 0,
             batch_size: int = 1000, device="cpu", fresh_layouts: bool | None = None, progress: bool = True,
             deterministic: bool = False, policy_name: str | None = None) -> dict:
    """Evaluates ``policy`` on one evaluation set and returns :func:`summarize`'s metrics.

    Args:
        policy: a TensorDict module writing ``action``, a baseline name, or a checkpoint path.
        env_cfg: an ``env`` config node (``conf/env/*.yaml``), see :func:`keys_rl.envs.make_env`.
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"``.
        episodes: number of episodes.
        seed: seed of the env's generator (and of a baseline built from a name).
        batch_size: parallel episodes per wave (capped at ``episodes``).
        device: torch device.
        fresh_layouts: ``None`` keeps ``env_cfg.fresh_layouts``.
        progress: tqdm progress bar.
        deterministic: act with the policy distribution's mode.
        policy_name: name reported in the metrics (default: the baseline name or class name).

    Returns:
        The metrics dict, plus ``seed``, ``batch_size``, ``deterministic``, ``budget``,
        ``mask_visited`` and ``env_id`` (the training id of ``env_cfg``).
    """
    from keys_rl.envs import make_env
    from keys_rl.ontology import Ontology

    onto = env_cfg["ontology"]
    module, name = resolve_policy(policy, seed=seed, device=device,
                                  ontology=onto if isinstance(onto, Ontology) else Ontology.load(onto))
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise ConfigError("eval.batch_size", batch_size, "a positive integer", "e.g. eval.batch_size=1000")
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError("eval.episodes", episodes, "a positive integer", "e.g. eval.episodes=1000")
    env = make_env(env_cfg, env_set, batch_size=min(batch_size, episodes), seed=seed, device=device,
                   privileged=needs_privileged(module), fresh_layouts=fresh_layouts)
    if hasattr(module, "to"):
        module = module.to(device)
    results = run_episodes(env, module, episodes, progress=progress, deterministic=deterministic)
    extra = {"seed": seed, "batch_size": env.batch_size[0], "deterministic": deterministic,
             "budget": env.budget, "mask_visited": env.mask_visited, "env_id": env_cfg["id"]}
    return summarize(results, env.ontology, policy_name or name, env_set, extra)


def format_summary(m: dict) -> str:
    """A plain-text table: the overall row, then one row per class."""
    layout = "fresh layouts" if m.get("fresh_layouts") else "fixed layouts"
    ids = m.get("env_ids", [])
    id_text = f"{ids[0]}..{ids[-1]}" if len(ids) > 1 else (str(ids[0]) if ids else "?")
    head = (f"policy={m['policy']}  env_set={m['env_set']}  episodes={m['episodes']}  "
            f"{layout}  env ids {id_text}")
    rows = [f"{'class':<16}{'episodes':>9}{'success':>16}{'steps to target':>20}"]

    def row(name, s):
        return (f"{name:<16}{s['episodes']:>9}{s['success_rate']:>9.3f} ± {s['success_std']:.2f}"
                f"{s['steps_to_target']:>13.2f} ± {s['steps_std']:.2f}")

    rows.append(row("all", m))
    rows.append("-" * len(rows[0]))
    rows += [row(name, s) for name, s in m["per_class"].items()]
    return "\n".join([head, *rows])


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _main(cfg) -> dict:
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    torch.manual_seed(cfg.seed)
    e = cfg.eval
    metrics = evaluate(
        cfg.policy, cfg.env, e.env_set, e.episodes, seed=cfg.seed, batch_size=e.batch_size, device=cfg.device,
        fresh_layouts=e.fresh_layouts, progress=e.progress, deterministic=e.deterministic,
    )
    metrics["config"] = OmegaConf.to_container(cfg, resolve=True)
    out_dir = Path(HydraConfig.get().runtime.output_dir)
    path = out_dir / "metrics.json"
    path.write_text(json.dumps(_json_safe(metrics), indent=2) + "\n")
    print(format_summary(metrics))
    print(f"metrics: {path}")
    return metrics


def _hydra_entry():
    import hydra

    from keys_rl.cli import run_cli

    main = hydra.main(version_base=None, config_path="../conf", config_name="evaluate")(run_cli(_main))
    return main()


if __name__ == "__main__":
    sys.exit(_hydra_entry())
