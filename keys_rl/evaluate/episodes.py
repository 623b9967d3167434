r"""The evaluation protocol: play a policy for ``N`` episodes, measure success, steps and paths.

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

Path metrics (env built with ``track_path=True``; ``python -m keys_rl.evaluate`` does so
unless ``eval.path=false``). The robot travels along pose–pose edges; a goal costs the
geodesic distance from the pose it stands at (:mod:`keys_rl.envs.geometry`: edge lengths,
or hops on the generator's maps). Every episode then starts at a pose drawn uniformly at
random (``env.start_pose`` if the env config sets one), from a generator of its own:
maps, targets and spawns, hence success and steps, are exactly those of the same seed
without path tracking. Beside them:

* ``path_length``: mean travelled length ``p_i`` over all episodes (a failed episode
  travels all its ``budget`` goals), ``path_length_success`` over successful ones;
* ``shortest_path_length``: mean of ``l_i``, the geodesic distance from the start pose
  to the nearest pose that sees an instance of the target;
* ``spl``: *success weighted by path length* (Anderson et al., 2018, "On Evaluation of
  Embodied Navigation Agents"),

  .. math::
      \mathrm{SPL} = \frac{1}{n} \sum_{i=1}^{n} S_i \, \frac{l_i}{\max(p_i, l_i)},

  adapted to the graph: the goal region is the set of poses that see an instance of
  the target (where a goal ends the episode successfully), ``l_i`` the shortest path to
  its nearest member and ``p_i`` the length of the goals' path. A start pose that sees
  the target itself has ``l_i = 0``; its ratio is 1 if the policy picks it first
  (``p_i = 0``) and 0 otherwise. ``spl`` is 1 only for a policy that walks straight to
  the nearest pose that sees the target; the oracles, which pick the *most likely* pose
  wherever it is, score well below 1 on success rates near 1 — SPL measures the path,
  not the search.

The same fields appear per class and per environment. On the generator's maps the
distances are chain coordinates, on a map file single-source Dijkstra on its junction
graph (:mod:`keys_rl.envs.paths`), so path tracking adds little work, also on SLAM maps of
thousands of poses; a map whose pose graph is not connected has no path lengths. Every
episode can be solved (targets never spawn only where no pose sees them), so ``l_i`` is
finite and the SPL a number.

:func:`run_episodes` plays the episodes, :func:`summarize` turns its per-episode results
into the metrics of ``metrics.json``, :func:`format_class_table` prints them as a table;
:func:`keys_rl.evaluate.evaluate` builds the env and the policy from a config, and
:func:`keys_rl.evaluate.evaluate_policy` runs the CLI's protocol on any actor in memory.

Example:
    >>> from keys_rl.baselines import make_baseline
    >>> from keys_rl.envs import SemanticMapEnv
    >>> r = run_episodes(SemanticMapEnv(batch_size=8, seed=0, privileged=True), make_baseline("oracle"), 8,
    ...                  progress=False)
    >>> sorted(r), r["success"].shape
    (['env_id', 'fresh_layouts', 'steps', 'success', 'target'], torch.Size([8]))
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from tqdm.auto import tqdm

from keys_rl import keys as K
from keys_rl.envs import SemanticMapEnv
from keys_rl.errors import check_int
from keys_rl.nn import EpisodeParamsCache

__all__ = ["PATH_FIELDS", "RESULT_FIELDS", "extra_class_note", "format_class_table", "new_class_note", "run_episodes",
           "spl_terms", "summarize"]

#: fields of :func:`run_episodes`' result, each a tensor of shape ``[n]``
RESULT_FIELDS = ("success", "steps", "target", "env_id")
#: further ``[n]`` fields when the env tracks paths (``track_path=True``)
PATH_FIELDS = ("path_length", "shortest_path_length")


def run_episodes(env, policy, episodes: int, progress: bool = True, *, deterministic: bool = False,
                 sub_batch: bool | None = None) -> dict:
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
        sub_batch: once the env would step only the rows still playing
            (:meth:`~keys_rl.envs.SemanticMapEnv.steps_partially`), only those rows act
            (TorchRL's ``"_step"``). A deterministic policy's results do not change, only the
            time; a policy that draws random numbers (the baselines' tie-breaks, a sampling
            actor) draws them for fewer rows, so its results are equally distributed but not
            the same numbers (e.g. the oracle on env 0: 1.391 vs 1.405 steps). Default:
            True for a :class:`~keys_rl.envs.SemanticMapEnv` and a policy without
            per-episode state of its own (not an :class:`~keys_rl.nn.EpisodeParamsCache`).

    Returns:
        A dict of CPU tensors: ``success [n]`` bool, ``steps [n]`` int64 (goals used until
        success, else until the episode ended), ``target [n]`` int64 (class id),
        ``env_id [n]`` int64 (environment id of the episode), and ``fresh_layouts``
        (0-d bool). If the env tracks paths (``track_path=True``), also
        ``path_length [n]`` float (length travelled until the episode ended) and
        ``shortest_path_length [n]`` float (:attr:`~keys_rl.envs.SemanticMapEnv.optimal_path_length`;
        NaN without a start pose).

    Shapes:
        - each wave: ``env.reset()`` -> ``[B]`` observations; ``env.step`` until all done.
    """
    check_int(episodes, "eval.episodes", fix="e.g. eval.episodes=1000")
    B = env.batch_size[0]
    max_steps = getattr(env, "budget", None)
    limit = (max_steps if max_steps is not None else 10_000) + 1
    track = bool(getattr(env, "track_path", False))
    has_start = track and getattr(env, "start_pose", None) is not None
    fields = RESULT_FIELDS + (PATH_FIELDS if track else ())
    out = {f: [] for f in fields}
    if sub_batch is None:  # a policy with per-episode state of its own (EpisodeParamsCache) acts on every row
        sub_batch = not isinstance(policy, EpisodeParamsCache)
    sub_batch = sub_batch and isinstance(env, SemanticMapEnv)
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
            if track:
                travelled = torch.zeros(B, device=td.device)
                shortest = (env.optimal_path_length.clone() if has_start
                            else torch.full((B,), float("nan"), device=td.device))
            for _ in range(limit):
                rows = (~finished).nonzero().squeeze(-1) if sub_batch and finished.any() else None
                if rows is not None and env.steps_partially(rows.numel()):  # few rows still play: only they act
                    keys = getattr(policy, "in_keys", None)
                    action = policy((td if keys is None else td.select(*keys, strict=False))[rows]).get(K.ACTION)
                    td.set(K.ACTION, torch.zeros(B, *action.shape[1:], dtype=action.dtype,
                                                 device=action.device).index_put((rows,), action))
                    td.set("_step", ~finished)
                    td = env.step(td)
                else:
                    td = env.step(policy(td))
                nxt: TensorDictBase = td.get("next")
                done = nxt.get(K.DONE).reshape(B)
                if track:
                    travelled = travelled + torch.where(finished, 0.0, nxt.get(K.DISTANCE).reshape(B))
                new = done & ~finished
                success = torch.where(new, nxt.get(K.TERMINATED).reshape(B), success)
                steps = torch.where(new, nxt.get(K.GOAL_COUNT).reshape(B), steps)
                finished = finished | done
                if finished.all():
                    break
                td = nxt
            else:
                raise RuntimeError(f"episodes did not end within {limit} steps (budget {max_steps})")
            take = min(B, episodes - done_eps)
            values = (success, steps, target, env_id) + ((travelled, shortest) if track else ())
            for name, value in zip(fields, values):
                out[name].append(value[:take].cpu())
            done_eps += take
            bar.update(take)
    bar.close()
    results = {name: torch.cat(values) for name, values in out.items()}
    results["fresh_layouts"] = torch.tensor(bool(getattr(env, "fresh_layouts", False)))
    return results


def spl_terms(success: torch.Tensor, path_length: torch.Tensor, shortest: torch.Tensor) -> torch.Tensor:
    r"""Per-episode SPL terms :math:`S_i \, l_i / \max(p_i, l_i)` (1 for a success with ``l = p = 0``).

    Args:
        success: ``[n]`` bool :math:`S_i`.
        path_length: ``[n]`` travelled lengths :math:`p_i`.
        shortest: ``[n]`` shortest-path lengths :math:`l_i` (NaN: no start pose, term NaN).

    Returns:
        ``[n]`` float64 terms; their mean is the SPL.

    Example:
        >>> spl_terms(torch.tensor([True, True, False, True]), torch.tensor([4.0, 2.0, 9.0, 0.0]),
        ...           torch.tensor([2.0, 2.0, 3.0, 0.0]))
        tensor([0.5000, 1.0000, 0.0000, 1.0000], dtype=torch.float64)
    """
    p, l = path_length.double(), shortest.double()
    longest = torch.maximum(p, l)
    ratio = torch.where(longest > 0, l / longest.clamp_min(1e-300), 1.0)
    return torch.where(torch.isnan(l), math.nan, success.double() * ratio)


def _mean_std(x: torch.Tensor, prefix: str) -> dict:
    nan = float("nan")
    n = x.numel()
    return {prefix: x.mean().item() if n else nan, f"{prefix}_std": x.std(correction=0).item() if n else nan}


def _stats(success: torch.Tensor, steps: torch.Tensor, path: torch.Tensor | None = None,
           shortest: torch.Tensor | None = None) -> dict:
    n = success.numel()
    s = success.double()
    ok = steps[success].double()
    nan = float("nan")
    out = {
        "episodes": n,
        "success_rate": s.mean().item() if n else nan,
        "success_std": s.std(correction=0).item() if n else nan,
        "success_sem": (s.std(correction=0) / math.sqrt(n)).item() if n else nan,
        "steps_to_target": ok.mean().item() if ok.numel() else nan,
        "steps_std": ok.std(correction=0).item() if ok.numel() else nan,
        "steps_sem": (ok.std(correction=0) / math.sqrt(ok.numel())).item() if ok.numel() else nan,
    }
    if path is not None:
        path = path.double()
        out.update(_mean_std(path, "path_length"))
        out["path_length_success"] = path[success].mean().item() if ok.numel() else nan
        if shortest is not None and n and not torch.isnan(shortest).all():
            out.update(_mean_std(shortest.double(), "shortest_path_length"))
            terms = spl_terms(success, path, shortest)
            out.update(_mean_std(terms, "spl"))
            out["spl_sem"] = (terms.std(correction=0) / math.sqrt(n)).item()
        else:
            out.update({"shortest_path_length": nan, "shortest_path_length_std": nan, "spl": nan, "spl_std": nan,
                        "spl_sem": nan})
    return out


def summarize(results: dict, ontology, policy_name: str, env_set: str, extra: dict | None = None) -> dict:
    """Aggregates :func:`run_episodes` results into the metrics of ``metrics.json``.

    Args:
        results: ``success``, ``steps``, ``target``, ``env_id`` tensors of shape ``[n]``
            (optionally ``fresh_layouts``, and the path fields ``path_length``,
            ``shortest_path_length``).
        ontology: the :class:`~keys_rl.world.Ontology` whose class ids ``target`` uses.
        policy_name: name to report (a baseline name or a checkpoint path).
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"``.
        extra: more fields to merge in (they override computed ones).

    Returns:
        A JSON-serialisable dict with ``policy``, ``env_set``, ``episodes``,
        ``success_rate``, ``success_std``, ``success_sem``, ``steps_to_target`` (mean over
        successful episodes; NaN if none), ``steps_std``, ``steps_sem``, ``per_class``
        ``{class: {success_rate, steps_to_target, episodes, ...}}`` (classes in
        ontology order, only those that occurred), ``per_env`` ``{id: {...}}``,
        ``fresh_layouts``, ``env_ids`` (sorted ids that occurred) and ``steps_hist``
        (``steps_hist[k]`` = successful episodes that took ``k`` goals: the exact
        distribution behind box plots, :mod:`keys_rl.report`). With path fields in
        ``results``, every level also has ``path_length`` (and ``_std``),
        ``path_length_success``, ``shortest_path_length`` (and ``_std``) and ``spl``
        (and ``_std``, ``_sem``); NaN where undefined (no start pose, no success).

    Example:
        >>> import torch
        >>> from keys_rl.world import Ontology
        >>> onto = Ontology.load("paper"); keys = onto.class_id("keys")
        >>> r = {"success": torch.tensor([True, False]), "steps": torch.tensor([3, 10]),
        ...      "target": torch.tensor([keys, keys]), "env_id": torch.tensor([0, 0])}
        >>> m = summarize(r, onto, "random", "train")
        >>> m["success_rate"], m["steps_to_target"], m["per_class"]["keys"]["episodes"], m["steps_hist"]
        (0.5, 3.0, 2, [0, 0, 0, 1])
    """
    success = results["success"].bool().cpu()
    steps = results["steps"].long().cpu()
    target = results["target"].long().cpu()
    env_id = results["env_id"].long().cpu()
    path = results["path_length"].cpu() if "path_length" in results else None
    shortest = results["shortest_path_length"].cpu() if path is not None and "shortest_path_length" in results else None

    def stats(sel=None):
        if sel is None:
            return _stats(success, steps, path, shortest)
        return _stats(success[sel], steps[sel], None if path is None else path[sel],
                      None if shortest is None else shortest[sel])

    per_class = {}
    for cid in sorted(set(target.tolist())):
        name = ontology.classes[cid] if 0 <= cid < len(ontology.classes) else str(cid)
        per_class[name] = stats(target == cid)
    per_env = {}
    for eid in sorted(set(env_id.tolist())):
        per_env[str(eid)] = stats(env_id == eid)
    fresh = results.get("fresh_layouts")
    summary = {
        "policy": str(policy_name),
        "env_set": env_set,
        **stats(),
        "per_class": per_class,
        "per_env": per_env,
        "fresh_layouts": None if fresh is None else bool(fresh),
        "env_ids": sorted(set(env_id.tolist())),
        "steps_hist": torch.bincount(steps[success]).tolist() if bool(success.any()) else [],
    }
    if extra:
        summary.update(extra)
    return summary


def format_class_table(m: dict) -> str:
    """A plain-text table: the overall row, then one row per class."""
    layout = "fresh layouts" if m.get("fresh_layouts") else "fixed layouts"
    ids = m.get("env_ids", [])
    id_text = f"{ids[0]}..{ids[-1]}" if len(ids) > 1 else (str(ids[0]) if ids else "?")
    head = (f"policy={m['policy']}  env_set={m['env_set']}  episodes={m['episodes']}  "
            f"{layout}  env ids {id_text}" + (f"  map {m['map']}" if m.get("map") else "")
            + (f"  start {m['start_pose']}" if "path_length" in m and m.get("start_pose") is not None else ""))
    paths = "path_length" in m
    rows = [f"{'class':<16}{'episodes':>9}{'success':>16}{'steps to target':>20}"
            + (f"{'path length':>14}{'SPL':>8}" if paths else "")]

    def row(name, s):
        text = (f"{name:<16}{s['episodes']:>9}{s['success_rate']:>9.3f} ± {s['success_std']:.2f}"
                f"{s['steps_to_target']:>13.2f} ± {s['steps_std']:.2f}")
        if paths:
            text += f"{s['path_length']:>14.2f}{s['spl']:>8.3f}"
        return text

    rows.append(row("all", m))
    rows.append("-" * len(rows[0]))
    rows += [row(name, s) for name, s in m["per_class"].items()]
    return "\n".join([head, *rows])


def extra_class_note(metrics: dict) -> str | None:
    """The note printed for a map with landmark classes outside the ontology (``None`` without any).

    Example:
        >>> extra_class_note({"map": "flat.json", "extra_classes": ["lamp"]})[:58]
        "note: map 'flat.json' has landmark classes outside the ont"
    """
    if not metrics.get("extra_classes"):
        return None
    return (f"note: map {metrics['map']!r} has landmark classes outside the ontology, kept as extra classes: "
            f"{metrics['extra_classes']}. They are never spawn sites (the oracles score them 0); a learned policy "
            "reads their word vectors (eval.allow_extra_classes=false refuses such a map).")


def new_class_note(metrics: dict) -> str | None:
    """The note printed when a learned policy met classes new to its checkpoint (``None`` without any).

    Example:
        >>> new_class_note({"new_classes": ["passport"]})[:53]
        'note: classes new to the checkpoint, embedded with it'
    """
    if not metrics.get("new_classes"):
        return None
    return (f"note: classes new to the checkpoint, embedded with its own vocabulary (known classes keep their "
            f"stored vectors): {metrics['new_classes']}.")
