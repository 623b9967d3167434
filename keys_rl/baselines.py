r"""Baseline policies: random and two oracles, as TensorDict modules.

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

Both oracles need the privileged keys of ``SemanticMapEnv(privileged=True)`` and
break ties (e.g. the poses that see the same landmark) uniformly at random.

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
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from keys_rl import keys as K
from keys_rl.errors import ConfigError
from keys_rl.masks import masked_max, uniform_choice

__all__ = ["BASELINES", "OraclePaperPolicy", "OraclePolicy", "RandomPolicy", "make_baseline"]


class _GreedyMaskedPolicy(TensorDictModuleBase):
    """Picks, per row, uniformly among the allowed entries of ``action_mask`` whose
    score is within ``atol`` of the row's best allowed score.

    With ``score_key=None`` every allowed entry ties: a uniformly random allowed action.

    Args:
        score_key: key of a ``[B, N]`` float score, or ``None``.
        seed: seed of the policy's own generator.
        atol: scores within ``atol`` of the maximum count as ties.

    Shapes:
        - input: ``action_mask [*B, N]`` (bool) and ``score_key [*B, N]``
        - output: ``action [*B]`` (int64)
    """

    name: str = ""

    def __init__(self, score_key: str | None = None, seed: int = 0, atol: float = 1e-6):
        super().__init__()
        self.score_key, self.atol = score_key, float(atol)
        self.in_keys = [K.ACTION_MASK] + ([score_key] if score_key else [])
        self.out_keys = [K.ACTION]
        self.seed = int(seed)
        self._generators: dict[torch.device, torch.Generator] = {}

    def set_seed(self, seed: int) -> None:
        """Restarts the policy's generator(s) from ``seed``."""
        self.seed = int(seed)
        self._generators.clear()

    def _generator(self, device: torch.device) -> torch.Generator:
        gen = self._generators.get(device)
        if gen is None:
            gen = self._generators[device] = torch.Generator(device=device).manual_seed(self.seed)
        return gen

    def candidates(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[*B, N]`` bool: the allowed entries with the best score (ties included)."""
        mask = tensordict.get(K.ACTION_MASK)
        if self.score_key is None:
            return mask
        score = tensordict.get(self.score_key)
        if score is None:
            raise KeyError(
                f"{type(self).__name__} reads {self.score_key!r}, which the tensordict lacks: build the env "
                "with privileged=True (make_env(..., privileged=True) or SemanticMapEnv(privileged=True))."
            )
        best = masked_max(score, mask)
        return mask & (score >= best - self.atol)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(K.ACTION, uniform_choice(self.candidates(tensordict), self._generator(tensordict.device)))
        return tensordict

    def extra_repr(self) -> str:
        return f"score_key={self.score_key!r}, seed={self.seed}"


class RandomPolicy(_GreedyMaskedPolicy):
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


class OraclePolicy(_GreedyMaskedPolicy):
    """Greedy on the exact posterior ``oracle_prob`` over ``action_mask``; random tie-breaking.

    Args:
        seed: seed of the tie-breaking generator.
        atol: scores within ``atol`` of the best count as ties.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"action_mask": torch.tensor([[True, True, False]]),
        ...                  "oracle_prob": torch.tensor([[0.2, 0.5, 0.9]])}, [1])
        >>> OraclePolicy()(td)["action"].item()
        1
    """

    name = "oracle"

    def __init__(self, seed: int = 0, atol: float = 1e-6):
        super().__init__(K.ORACLE_PROB, seed, atol)


class OraclePaperPolicy(_GreedyMaskedPolicy):
    """Greedy on ``oracle_paper`` (the most likely single landmark seen from a pose)
    over ``action_mask``; random tie-breaking.

    Args:
        seed: seed of the tie-breaking generator.
        atol: scores within ``atol`` of the best count as ties.
    """

    name = "oracle_paper"

    def __init__(self, seed: int = 0, atol: float = 1e-6):
        super().__init__(K.ORACLE_PAPER, seed, atol)


_REGISTRY = {cls.name: cls for cls in (RandomPolicy, OraclePolicy, OraclePaperPolicy)}
#: names accepted by :func:`make_baseline` (and by ``policy=`` on the CLIs)
BASELINES: tuple[str, ...] = tuple(_REGISTRY)


def make_baseline(name: str, seed: int = 0) -> _GreedyMaskedPolicy:
    """Builds a baseline policy by name.

    Args:
        name: one of :data:`BASELINES` (``"random"``, ``"oracle"``, ``"oracle_paper"``).
        seed: seed of the policy's own generator.

    Raises:
        ConfigError: for an unknown name (names the closest match).

    Example:
        >>> make_baseline("oracle_paper").in_keys
        ['action_mask', 'oracle_paper']
    """
    cls = _REGISTRY.get(name) if isinstance(name, str) else None
    if cls is None:
        close = difflib.get_close_matches(str(name), BASELINES, n=1)
        fix = f"did you mean policy={close[0]}?" if close else f"use policy=<{'|'.join(BASELINES)}>"
        raise ConfigError(
            "policy", name, f"a baseline name ({', '.join(BASELINES)}) or the path of a policy checkpoint file", fix
        )
    return cls(seed=seed)


def register_baseline(cls: type) -> None:
    """Adds a baseline class (with a ``name`` and a ``seed`` argument) to :data:`BASELINES` / :func:`make_baseline`."""
    global BASELINES
    _REGISTRY[cls.name] = cls
    BASELINES = tuple(_REGISTRY)


# the path-aware baselines (keys_rl/path_baselines.py) build on the classes above and register themselves
import keys_rl.path_baselines  # noqa: E402,F401
