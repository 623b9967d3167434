"""The greedy masked policy every baseline builds on: uniform among the allowed entries with the best score.

:class:`GreedyMaskedPolicy` reads ``action_mask`` and a ``[B, N]`` score (an observation entry, or what a
subclass's :meth:`~GreedyMaskedPolicy.scores` computes) and writes ``action``: a uniformly random allowed
entry among those that tie with the best. Its generator is its own, so it never draws from the env's.
:class:`GreedyOnScore` is greedy on one privileged observation entry (the oracles of :mod:`keys_rl.baselines`).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> td = TensorDict({"action_mask": torch.tensor([[True, True, False]]),
    ...                  "score": torch.tensor([[0.2, 0.5, 0.9]])}, [1])
    >>> GreedyMaskedPolicy("score")(td)["action"].item()  # the best allowed entry
    1
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from keys_rl import keys as K
from keys_rl.masks import masked_max, uniform_choice

__all__ = ["GreedyMaskedPolicy", "GreedyOnScore"]


class GreedyMaskedPolicy(TensorDictModuleBase):
    """Picks, per row, uniformly among the allowed entries of ``action_mask`` whose
    score is within ``atol`` of the row's best allowed score.

    With ``score_key=None`` every allowed entry ties: a uniformly random allowed action.

    Args:
        score_key: key of a ``[B, N]`` float score, or ``None``.
        seed: seed of the policy's own generator.
        atol: scores within ``atol`` of the maximum count as ties (:attr:`relative_ties`: within the fraction
            ``atol`` of it).

    Shapes:
        - input: ``action_mask [*B, N]`` (bool) and ``score_key [*B, N]``
        - output: ``action [*B]`` (int64)
    """

    name: str = ""
    #: ties are scores within ``atol`` of the best (False), or within the fraction ``atol`` of it (True)
    relative_ties: bool = False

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

    def scores(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[*B, N]`` float: the score the policy is greedy on (here: the entry ``score_key``)."""
        score = tensordict.get(self.score_key)
        if score is None:
            raise KeyError(
                f"{type(self).__name__} reads {self.score_key!r}, which the tensordict lacks: build the env "
                "with privileged=True (make_env(..., privileged=True) or SemanticMapEnv(privileged=True))."
            )
        return score

    def candidates(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[*B, N]`` bool: the allowed entries with the best score (ties included)."""
        mask = tensordict.get(K.ACTION_MASK)
        if self.score_key is None:
            return mask
        score = self.scores(tensordict)
        best = masked_max(score, mask)
        return mask & (score >= (best * (1.0 - self.atol) if self.relative_ties else best - self.atol))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(K.ACTION, uniform_choice(self.candidates(tensordict), self._generator(tensordict.device)))
        return tensordict

    def extra_repr(self) -> str:
        return f"score_key={self.score_key!r}, seed={self.seed}"


class GreedyOnScore(GreedyMaskedPolicy):
    """Greedy on the privileged entry :attr:`score` over ``action_mask``; random tie-breaking.

    Args:
        seed: seed of the tie-breaking generator.
        atol: scores within ``atol`` of the best count as ties.
    """

    score: str = ""

    def __init__(self, seed: int = 0, atol: float = 1e-6):
        super().__init__(self.score, seed, atol)
