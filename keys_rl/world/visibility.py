"""Which nodes a set of nodes sees: one scatter over a map's (landmark, pose) visibility edges.

Visibility is symmetric: a pose sees a landmark exactly when the landmark is seen from the
pose. So one function answers both directions, given the edges' two ends in the order asked
for: the landmarks seen from a set of poses (the landmarks known empty after failed visits,
those some pose sees at all) and the poses that see a set of landmarks (the poses that find
a spawned object). The edges are a map's ``visibility`` (:class:`~keys_rl.world.SemanticMap`:
``[2, E]``, landmark then pose) or a batch's packed ``lm_src`` / ``lm_dst`` / ``lm_edge_mask``
(:func:`keys_rl.envs.landmark_edges`, ``[n, E]`` each).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["visible_from"]


def visible_from(flag: Tensor, frm: Tensor, to: Tensor, edge_mask: Tensor | None = None) -> Tensor:
    """The nodes at the ``to`` end of an edge whose ``frm`` end is flagged.

    With ``frm`` the edges' pose ends and ``to`` their landmark ends: the landmarks seen from a
    flagged pose; the other way round: the poses that see a flagged landmark.

    Args:
        flag: ``[..., N]`` bool, the flagged nodes.
        frm, to: ``[..., E]`` int64 node indices of the edges' two ends.
        edge_mask: ``[..., E]`` bool, the edges that exist (``False``: padding); ``None``: all.

    Returns:
        ``[..., N]`` bool: ``out[..., v]`` is whether some existing edge joins ``v`` (as ``to``) to a
        flagged node (as ``frm``).

    Shapes:
        - leading dimensions ``...`` (none for one map, ``[n]`` for a batch) shared by all four.

    Example:
        >>> import torch
        >>> lm, pose = torch.tensor([3, 3, 4]), torch.tensor([0, 1, 1])  # landmark 3 seen from poses 0, 1; 4 from 1
        >>> flag = torch.tensor([True, False, False, False, False])       # pose 0 visited
        >>> visible_from(flag, pose, lm).tolist()                        # the landmarks it sees
        [False, False, False, True, False]
        >>> visible_from(torch.tensor([False, False, False, False, True]), lm, pose).tolist()  # poses seeing 4
        [False, True, False, False, False]
    """
    hit = flag.gather(-1, frm)
    if edge_mask is not None:
        hit = hit & edge_mask
    return torch.zeros_like(flag).scatter_reduce(-1, to, hit, "amax")
