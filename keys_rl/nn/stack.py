"""The network half of a stack of agents (:class:`keys_rl.envs.AgentStackEnv` is the env half).

:class:`StackedPolicyNet` runs agent ``k``'s own :class:`~keys_rl.nn.GCNPolicyNet` on its
rows, so a row's logits and the gradients of agent ``k``'s weights are those of its single run.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from keys_rl.nn.gcn import GCNPolicyNet

__all__ = ["StackedPolicyNet"]


class StackedPolicyNet(nn.Module):
    """``K`` policy networks side by side: network ``k`` computes the logits of rows ``[kB, (k+1)B)``.

    Takes the inputs of :class:`~keys_rl.nn.GCNPolicyNet` with a leading batch
    dimension of exactly ``K * rows`` and returns their logits; each network sees its own
    rows only, so its outputs and gradients are those of a single run of it.

    Args:
        nets: the ``K`` networks (e.g. each built under its own seed).
        rows: rows per agent ``B``.
    """

    def __init__(self, nets: Sequence[GCNPolicyNet], rows: int):
        super().__init__()
        self.nets = nn.ModuleList(nets)
        self.rows = int(rows)

    def forward(self, *inputs: Tensor | None) -> Tensor:
        K, B = len(self.nets), self.rows
        n = inputs[0].shape[0]
        if n != K * B:
            raise ValueError(f"StackedPolicyNet of {K} agents x {B} rows got {n} rows; it runs on whole stacked "
                             "batches only (evaluate an agent with its own network, stack.nets[k]).")
        outs = [net(*(x if x is None else x[k * B:(k + 1) * B] for x in inputs)) for k, net in enumerate(self.nets)]
        return torch.cat(outs)
