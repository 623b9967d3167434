"""A training run's directories and files: where it writes, its agents' configs, whether it is already done.

Example:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({"agents": 2, "agent_seeds": None, "agent_env_ids": None, "seed": 3, "run_dir": "r",
    ...                         "env": {"id": 0}})
    >>> [str(d) for _, d in agent_configs(cfg, Path("r"))]
    ['r/agent0_env0_seed3', 'r/agent1_env0_seed4']
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf

from keys_rl.config_keys import config_diff
from keys_rl.errors import ConfigError, check_int
from keys_rl.store.atomic import atomic_write
from keys_rl.store.jsonio import plain

__all__ = ["agent_configs", "finished_metrics", "run_directory", "write_metrics"]


def run_directory(cfg) -> Path:
    """``cfg.run_dir`` if set, else Hydra's output directory (``outputs/train/<date>/<time>`` outside Hydra).

    ``resume=true`` continues the snapshot of the directory it gets here: with Hydra's
    single-run default (a new timestamped directory) there is nothing to continue, so a
    resumed single run needs the killed run's ``run_dir=`` (a multirun's job directories
    are fixed by the sweep, so resuming a sweep needs nothing more).
    """
    if cfg.run_dir:
        return Path(cfg.run_dir)
    hydra = HydraConfig.get() if HydraConfig.initialized() else None
    if cfg.resume and (hydra is None or hydra.mode != RunMode.MULTIRUN):
        raise ConfigError("resume", True, "the directory of the run to continue (a new run directory has no snapshot)",
                          "add run_dir=<the killed run's directory>, e.g. run_dir=outputs/train/<date>/<time> "
                          "resume=true")
    if hydra is not None and hydra.runtime.output_dir:
        return Path(hydra.runtime.output_dir)
    return Path("outputs/train") / time.strftime("%Y-%m-%d/%H-%M-%S")


def agent_configs(cfg, run_dir: Path) -> list[tuple]:
    """``[(config, run_dir)]`` of every agent of a run: itself for ``agents=1``, else one per agent.

    With ``agents=K > 1``, agent ``k`` gets ``seed = agent_seeds[k]`` (default
    ``seed + k``), ``env.id = agent_env_ids[k]`` (default ``env.id``), ``agents=1`` and
    the directory ``<run_dir>/agent<k>_env<id>_seed<seed>``: the config and directory a
    single run of it would have, so its ``metrics.json`` records the same config.
    """
    K = check_int(cfg.agents, "agents", fix="e.g. agents=10 (independent agents trained in one process)")
    if K == 1:
        if cfg.agent_seeds or cfg.agent_env_ids:
            raise ConfigError("agents", 1, "agents > 1 when agent_seeds or agent_env_ids are given",
                              "set agents to their length")
        return [(cfg, run_dir)]
    seeds = list(cfg.agent_seeds or [int(cfg.seed) + k for k in range(K)])
    ids = list(cfg.agent_env_ids or [int(cfg.env.id)] * K)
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


def finished_metrics(cfg, run_dir: Path, resolved: dict) -> dict | None:
    """The run directory's final ``metrics.json`` if it exists and was produced by this config.

    ``None`` (train again) when the file is missing, torn, lacks an ``eval.env_sets``
    entry, or records a config that differs outside :data:`~keys_rl.config_keys.VOLATILE` (printed).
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


def write_metrics(run_dir: Path, metrics: dict) -> Path:
    """Writes ``<run_dir>/metrics.json`` atomically (a temporary file and a rename): a reader never sees half of it."""
    text = json.dumps(plain(metrics), indent=2) + "\n"
    return atomic_write(run_dir / "metrics.json", lambda tmp: tmp.write_text(text))
