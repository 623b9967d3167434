"""``evaluate_policy``: any in-memory actor on the project's seeded evaluation protocol.

The episodes and metrics of ``python -m keys_rl.evaluate`` (:mod:`keys_rl.evaluate.episodes`'s waves of full
resets, so every policy evaluated with one seed plays the same maps, targets and spawns as the baselines
and the checkpoints), for an actor a TorchRL user holds in memory: a :func:`keys_rl.nn.make_actor` actor,
a ``QValueActor``, a baseline, any TensorDict module that reads the observations and writes ``action``.

``evaluate_policy(actor, env_set=s, episodes=n, seed=k)`` gives the metrics that
``python -m keys_rl.evaluate policy=<actor's checkpoint> eval.env_set=s eval.episodes=n seed=k`` writes to
``metrics.json`` (without its ``config`` entry), with the CLI's defaults (``conf/evaluate.yaml``: 1,000
episodes in waves of 1,000, sampled actions, random start poses and path metrics). Like the CLI, it seeds
torch's global generator with ``seed`` before the episodes (a sampling actor draws its goals from it). It
does not change the process's thread count (the CLI's ``threads=1`` is ``torch.set_num_threads(1)``).
"""

from __future__ import annotations

from collections.abc import Mapping

from omegaconf import OmegaConf

from keys_rl.compute import Compute
from keys_rl.conf import group_defaults
from keys_rl.evaluate.run import evaluate

__all__ = ["evaluate_policy"]


def evaluate_policy(actor, env_set: str = "train", episodes: int = 1000, seed: int = 0, *, env="paper",
                    world: Mapping | None = None, batch_size: int = 1000, device="cpu", deterministic: bool = False,
                    path: bool = True, progress: bool = False, map=None, name: str | None = None) -> dict:
    """The metrics of ``actor`` on ``episodes`` seeded episodes of ``env_set``, as ``python -m keys_rl.evaluate``.

    Args:
        actor: a TensorDict module writing ``action`` (a policy checkpoint path or a baseline name work too).
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"``.
        episodes: number of episodes (``eval.episodes``).
        seed: the evaluation seed (the CLI's ``seed``): the env's generator, and torch's global one.
        env: an ``env`` config name (``conf/env/<name>.yaml``, default the paper's) or an ``env`` config node.
        world: fields replacing those of the env config's ``world`` (e.g. a smaller map for a quick look).
        batch_size, deterministic, path, map: ``eval.batch_size``, ``eval.deterministic``, ``eval.path``,
            ``eval.map``.
        device: torch device (a checkpoint or baseline named by ``actor`` is built in the default ``compute`` mode).
        progress: tqdm progress bar.
        name: the ``policy`` entry of the metrics (default: the actor's class name).

    Returns:
        :func:`keys_rl.evaluate.evaluate`'s metrics: ``success_rate``, ``steps_to_target``, ``spl``,
        ``per_class``, ``per_env``, ...

    Example:
        >>> from keys_rl.baselines import make_baseline
        >>> tiny = {"num_poses": 50, "landmarks_min": 5, "landmarks_max": 20}
        >>> m = evaluate_policy(make_baseline("random"), episodes=20, seed=3, world=tiny)
        >>> m["episodes"], m["seed"], 0.0 <= m["success_rate"] <= 1.0
        (20, 3, True)
    """
    env_cfg = OmegaConf.create(group_defaults("env", env) if isinstance(env, str) else env)  # (a copy)
    if world:
        env_cfg.world = OmegaConf.merge(env_cfg.world, dict(world))
    return evaluate(actor, env_cfg, env_set, episodes, seed=seed, batch_size=batch_size,
                    compute=Compute(device=str(device)), progress=progress, deterministic=deterministic, path=path,
                    map=map, policy_name=name)
