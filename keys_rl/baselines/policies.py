r"""Baseline policies: random and six oracles, as TensorDict modules.

Every baseline reads ``action_mask`` (poses that may be chosen) and writes ``action``
(a node index). None of them touches the environment's random generator: each one
owns a :class:`torch.Generator`, so swapping policies never changes the maps, targets
or spawns an environment draws.

* :class:`RandomPolicy` (``"random"``): a uniformly random allowed pose. With the
  env's default ``mask_visited=True`` the mask holds the unvisited poses, so it never
  picks the same pose twice (the paper's random baseline).
* :class:`OraclePolicy` (``"oracle"``): greedy on ``oracle_prob``, the exact posterior
  probability that a pose sees an instance of the target,

  .. math::
      p_i = 1 - \prod_{l \in \mathcal{N}(i) \setminus \mathcal{C}} \bigl(1 - P(c_t \mid c_l)\bigr),

  where :math:`\mathcal{N}(i)` are the landmarks seen from pose :math:`i` and
  :math:`\mathcal{C}` the landmarks already seen from a visited pose (known to hold no
  target). Visiting a pose in vain therefore lowers the score of every pose that shares
  a landmark with it.
* :class:`OraclePaperPolicy` (``"oracle_paper"``): greedy on ``oracle_paper``, the
  largest :math:`P(c_t \mid c_l)` of a single landmark seen from the pose — the
  paper's wording ("the probability of finding the target object at any pose node")
  read as the most likely landmark. It does not update after a failed visit.
* :class:`OracleStaticPolicy` (``"oracle_static"``): greedy on the *first step's*
  ``oracle_prob``, kept for the whole episode (visited poses masked): the exact oracle
  without posterior updates: a memoryless policy (one whose scores depend on the map and
  the target only, as the paper's GCN) ranking poses by their first-step probability. Not
  an upper bound for such a policy: a fixed order that ranks a pose lower when a better
  pose sees the same landmarks beats it (docs/results.md).
* :class:`OraclePriorPolicy` (``"oracle_prior"``): the Bayes-optimal greedy searcher that
  knows the ontology (which furniture the target may spawn near) and the prior of ``P``
  (``U(spawn_low, spawn_high)`` per allowed pair), not ``P``: the ceiling on environments
  whose hidden model no policy has seen (:func:`keys_rl.world.search.prior_scores`). It reads
  no privileged key: the map, the target and ``action_mask`` (visited poses masked, the
  env's default ``mask_visited=True``) are all it needs.
* :class:`OracleBlindPolicy` (``"oracle_blind"``): knows ``P`` but not the target; greedy
  on the posterior of the episode's target marginalised over the env's target law
  (:func:`keys_rl.world.search.blind_scores`), so ``oracle`` minus ``oracle_blind`` is what
  knowing the target can earn.
* :class:`~keys_rl.baselines.paths.TravelOraclePolicy` (``"oracle_travel"``): greedy on ``oracle_prob``
  per distance from the current pose (:mod:`keys_rl.baselines.paths`).

All build on :class:`~keys_rl.baselines.greedy.GreedyMaskedPolicy`. The oracles except ``oracle_prior`` need the
privileged keys of ``SemanticMapEnv(privileged=True)``; all break ties (e.g. the poses that see the same
landmark) uniformly at random.

Example:
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.baselines import make_baseline
    >>> env = SemanticMapEnv(batch_size=8, privileged=True, seed=0)
    >>> td = env.rollout(10, make_baseline("oracle", seed=0), break_when_any_done=False)
    >>> td["next", "reward"].shape
    torch.Size([8, 10, 1])
"""

from __future__ import annotations

import difflib

import torch
from tensordict import TensorDict, TensorDictBase

from keys_rl import keys as K
from keys_rl.envs import landmark_edges
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.baselines.greedy import GreedyMaskedPolicy, GreedyOnScore
from keys_rl.baselines.paths import TravelOraclePolicy
from keys_rl.world import WorldConfig, as_ontology, visible_from
from keys_rl.world.search import prior_log_moments, prior_scores

__all__ = ["BASELINES", "check_baseline_names", "OracleBlindPolicy", "OraclePaperPolicy", "OraclePolicy", "OraclePriorPolicy",
           "OracleStaticPolicy", "RandomPolicy", "make_baseline"]


class RandomPolicy(GreedyMaskedPolicy):
    """Uniformly random allowed pose (``action_mask``); never a landmark, and with the
    env's default ``mask_visited=True`` never a visited pose.

    Args:
        seed: seed of the policy's own generator.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"action_mask": torch.tensor([[False, True, False, True]])}, [1])
        >>> RandomPolicy(seed=0)(td)["action"].item() in (1, 3)
        True
    """

    name = "random"

    def __init__(self, seed: int = 0):
        super().__init__(None, seed)


class OraclePolicy(GreedyOnScore):
    """Greedy on the exact posterior ``oracle_prob`` over ``action_mask``; random tie-breaking.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"action_mask": torch.tensor([[True, True, False]]),
        ...                  "oracle_prob": torch.tensor([[0.2, 0.5, 0.9]])}, [1])
        >>> OraclePolicy()(td)["action"].item()
        1
    """

    name = "oracle"
    score = K.ORACLE_PROB


class OraclePaperPolicy(GreedyOnScore):
    """Greedy on ``oracle_paper`` (the most likely single landmark seen from a pose)
    over ``action_mask``; random tie-breaking.
    """

    name = "oracle_paper"
    score = K.ORACLE_PAPER


class OracleStaticPolicy(GreedyOnScore):
    """Greedy on ``oracle_static`` (the first step's exact posterior, never updated) over
    ``action_mask``; random tie-breaking.
    """

    name = "oracle_static"
    score = K.ORACLE_STATIC


class OracleBlindPolicy(GreedyOnScore):
    """Greedy on ``oracle_blind`` (the exact posterior of a searcher that does not know the
    target) over ``action_mask``; random tie-breaking.
    """

    name = "oracle_blind"
    score = K.ORACLE_BLIND


class OraclePriorPolicy(GreedyMaskedPolicy):
    """Greedy on the posterior of a searcher that knows the ontology and the prior of ``P``, not ``P``.

    The scores (:func:`keys_rl.world.search.prior_scores`) come from the observation alone:
    the landmarks seen from a visited pose (``pose_mask & ~action_mask``) are known empty, so
    the env must mask visited poses (``mask_visited=True``, its default).

    Args:
        ontology: the env's :class:`~keys_rl.world.Ontology` (or a name/path; default ``"paper"``):
            which furniture each target may spawn near.
        world: the env's :class:`~keys_rl.world.WorldConfig` (or a mapping): the prior's range
            ``spawn_low``, ``spawn_high``.
        seed: seed of the tie-breaking generator.
        atol: scores within ``atol`` of the best count as ties.

    Example:
        >>> from keys_rl import SemanticMapEnv
        >>> env = SemanticMapEnv(batch_size=4, seed=0)
        >>> td = env.rollout(3, OraclePriorPolicy(), break_when_any_done=False)
        >>> td["action"].shape
        torch.Size([4, 3])
    """

    name = "oracle_prior"

    def __init__(self, ontology=None, world=None, seed: int = 0, atol: float = 1e-6):
        super().__init__(self.name, seed, atol)  # (no entry of that name is read: scores() computes the score)
        self.in_keys = [K.ACTION_MASK, K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK, K.TARGET,
                        K.GOAL_COUNT]
        self.ontology, self.world = as_ontology(ontology), WorldConfig.from_config(world)
        self._allowed = self.ontology.allowed
        self._log_moments = torch.zeros(0, dtype=torch.float64)
        self._edge_cache = None  # (the map tensors and their versions, their packed edges): _landmark_edges

    def scores(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[B, N]`` :func:`~keys_rl.world.search.prior_scores` of the observation."""
        cls, pose, mask = tensordict.get(K.NODE_CLASS), tensordict.get(K.POSE_MASK), tensordict.get(K.ACTION_MASK)
        batch = cls.shape[:-1]
        cls, pose, mask = cls.reshape(-1, cls.shape[-1]), pose.reshape(cls.shape), mask.reshape(cls.shape)
        visited = pose & ~mask
        steps = tensordict.get(K.GOAL_COUNT).reshape(-1)
        if bool(((steps > 0) & (steps < pose.sum(-1)) & ~visited.any(-1)).any()):
            raise KeysRLError(
                "oracle_prior infers the visited poses from action_mask, but the env offers visited poses again "
                "(mask_visited=false). Fix: set env.mask_visited=true (the default) for oracle_prior.")
        src, dst, emask = self._landmark_edges(tensordict)
        allowed = self._allowed.to(cls.device)
        C = allowed.shape[-1]
        lm = tensordict.get(K.NODE_MASK).reshape(cls.shape) & ~pose & (cls < C)  # extra classes never hold one
        target = tensordict.get(K.TARGET).reshape(-1)
        seen = visible_from(pose, dst, src, emask)  # seen from some pose
        relevant = lm & seen & allowed[target].gather(1, cls.clamp_max(C - 1))
        checked = visible_from(visited, dst, src, emask)
        if len(self._log_moments) < cls.shape[-1] + 2:
            self._log_moments = prior_log_moments(cls.shape[-1] + 1, self.world.spawn_low, self.world.spawn_high)
        score = prior_scores(src, dst, emask, cls, relevant, checked, self._log_moments)
        return score.to(torch.float32).reshape(*batch, -1)

    def _landmark_edges(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(lm_src, lm_dst, lm_edge_mask)`` ``[B, E]`` of the observed maps (:func:`~keys_rl.envs.landmark_edges`),
        built once per batch of maps: the env hands out the very same map tensors at every step of the episodes
        a reset began, so they are reused while ``edge_index``, ``edge_mask`` and ``pose_mask`` are those
        tensors, unmodified (same object and version counter); any other maps are packed anew."""
        maps = tuple(tensordict.get(k) for k in K.GEOMETRY_KEYS)
        cached = self._edge_cache
        if cached is None or not all(t is c and t._version == v for t, (c, v) in zip(maps, cached[0])):
            edges = landmark_edges(TensorDict(dict(zip(K.GEOMETRY_KEYS, maps)), tensordict.batch_size).reshape(-1))
            self._edge_cache = cached = (tuple((t, t._version) for t in maps),
                                         (edges["lm_src"], edges["lm_dst"], edges["lm_edge_mask"]))
        return cached[1]

    def extra_repr(self) -> str:
        return (f"ontology={self.ontology.name!r}, prior=U({self.world.spawn_low}, {self.world.spawn_high}), "
                f"seed={self.seed}")


_REGISTRY = {cls.name: cls for cls in (RandomPolicy, OraclePolicy, OraclePaperPolicy, OracleStaticPolicy,
                                       OraclePriorPolicy, OracleBlindPolicy, TravelOraclePolicy)}
#: names accepted by :func:`make_baseline` (and by ``policy=`` on the CLIs)
BASELINES: tuple[str, ...] = tuple(_REGISTRY)


def make_baseline(name: str, seed: int = 0, *, ontology=None, world=None) -> GreedyMaskedPolicy:
    """Builds a baseline policy by name.

    Args:
        name: one of :data:`BASELINES` (``"random"``, ``"oracle"``, ``"oracle_paper"``,
            ``"oracle_static"``, ``"oracle_prior"``, ``"oracle_blind"``).
        seed: seed of the policy's own generator.
        ontology, world: the env's ontology and world config, for ``oracle_prior`` (which
            knows the allowed pairs and the prior of ``P``); ignored by the others.

    Raises:
        ConfigError: for an unknown name (names the closest match).

    Example:
        >>> make_baseline("oracle_paper").in_keys
        ['action_mask', 'oracle_paper']
    """
    cls = _REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        raise _unknown(name, "policy", name, "a baseline name ({}) or the path of a policy checkpoint file",
                       "policy={}")
    if cls is OraclePriorPolicy:
        return cls(ontology, world, seed=seed)
    return cls(seed=seed)


def check_baseline_names(names, key: str = "eval.baselines") -> None:
    """Refuses, before any work, a list of baseline names with one that :func:`make_baseline` does not know.

    Example:
        >>> check_baseline_names(["oracle", "oracle_prio"])
        Traceback (most recent call last):
        ...
        keys_rl.errors.ConfigError: eval.baselines=['oracle', 'oracle_prio'] is invalid: ...
    """
    names = list(names or [])
    for name in names:
        if name not in _REGISTRY:
            fixed = [n if n != name else "{}" for n in names]
            raise _unknown(name, key, names, "a list of baseline names ({})", f"{key}=[{','.join(fixed)}]")


def _unknown(name, key: str, value, expected: str, fix: str) -> ConfigError:
    """The ConfigError for an unknown baseline ``name`` given as ``key=value``; ``fix`` has ``{}`` for the name."""
    close = difflib.get_close_matches(str(name), BASELINES, n=1)
    hint = f"did you mean {fix.format(close[0])}?" if close else f"use {fix.format('<' + '|'.join(BASELINES) + '>')}"
    return ConfigError(key, value, expected.format(", ".join(BASELINES)), hint)


def register_baseline(cls: type) -> None:
    """Adds a baseline class (with a ``name`` and a ``seed`` argument) to :data:`BASELINES` / :func:`make_baseline`."""
    global BASELINES
    _REGISTRY[cls.name] = cls
    BASELINES = tuple(_REGISTRY)
