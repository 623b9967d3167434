"""The sampler's source of uniform numbers during training: one block per wave of episodes.

:class:`~keys_rl.nn.distributions.InverseCDFMaskedCategorical` draws an action from one
uniform number per row; :class:`WaveUniforms` supplies those numbers so that the random
streams do not depend on how long a wave of episodes lasts.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor

__all__ = ["WaveUniforms"]


class WaveUniforms:
    """The sampler's uniform numbers, drawn per wave of episodes: ``steps`` numbers per row at the wave's first call.

    A training update plays one wave (every row from a reset, at most ``steps`` goals:
    the budget). Drawing the wave's numbers when it starts leaves the generators in a
    state that does not depend on how many steps the wave lasted, so

    * the collection loop needs no step-by-step knowledge of which rows still play to
      keep the random streams right (an accelerator is never waited for to know it:
      :func:`keys_rl.envs.rollout.rollout_episodes`), and
    * an agent of a stack draws exactly the numbers of its single run, however long the
      other agents' episodes last.

    Step ``t`` of a wave gets row ``r``'s number ``u[t, r]`` of ``torch.rand(steps, rows, 1)``
    (per agent: ``generators[k]``'s draw for its ``rows`` rows); the same law as drawing per
    step. Calls before the first :meth:`new_wave` or past a wave's ``steps`` draw per call.

    Args:
        steps: numbers per row and wave (the env's budget).
        generators: None: the global RNG (one agent); else one ``torch.Generator`` per
            agent of a stack, each for ``rows`` consecutive rows.
        rows: rows per agent (with ``generators``).

    Example:
        >>> import torch
        >>> uniforms = WaveUniforms(steps=3)
        >>> _ = torch.manual_seed(0); uniforms.new_wave()
        >>> drawn = torch.stack([uniforms(2, torch.float32, "cpu") for _ in range(2)])  # a wave of 2 steps
        >>> _ = torch.manual_seed(0); torch.equal(drawn, torch.rand(3, 2, 1)[:2])
        True
    """

    def __init__(self, steps: int, generators: Sequence[torch.Generator] | None = None, rows: int | None = None):
        self.steps = int(steps)
        self.generators = None if generators is None else list(generators)
        self.rows = None if rows is None else int(rows)
        if self.generators is not None and self.rows is None:
            raise ValueError("WaveUniforms with one generator per agent needs rows (rows per agent).")
        self._block: Tensor | None = None
        self._next, self._starting = 0, False

    def new_wave(self) -> None:
        """The next call starts a wave: it draws all the wave's numbers."""
        self._starting, self._block = True, None

    def _draw(self, lead: tuple, n: int, dtype: torch.dtype, device) -> Tensor:
        if self.generators is None:
            return torch.rand(*lead, n, 1, dtype=dtype, device=device)
        if n != len(self.generators) * self.rows:
            raise ValueError(f"WaveUniforms of {len(self.generators)} agents x {self.rows} rows asked for {n} numbers.")
        return torch.cat([torch.rand(*lead, self.rows, 1, generator=g, dtype=dtype, device=device)
                          for g in self.generators], dim=-2)

    def __call__(self, n: int, dtype: torch.dtype, device) -> Tensor:
        if self._starting:
            self._block, self._next, self._starting = self._draw((self.steps,), n, dtype, device), 0, False
        if self._block is None or self._next >= self.steps:
            return self._draw((), n, dtype, device)
        if self._block.shape[1] != n:
            raise ValueError(f"WaveUniforms: this wave has {self._block.shape[1]} rows, a step asked for {n}; "
                             "call new_wave() before each wave of episodes.")
        self._next += 1
        return self._block[self._next - 1]
