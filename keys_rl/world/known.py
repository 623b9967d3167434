"""Known instances: landmarks of the target's own class in a map (a cup the segmenter saw), as evidence.

A map may already hold an object of the class a query or an episode asks for. With
probability ``instance_stays`` (``WorldConfig.instance_stays``) it is still there
(:func:`keys_rl.world.spawn.landmark_probs`: the env's spawns and the oracles' posterior
include it); else the search goes on as without it. For a policy that reads no spawn model
(a learned or the random one), :func:`known_instance_scores` puts the poses that see a
known instance first, as ``python -m keys_rl.query`` ranks them.

Example:
    >>> from keys_rl.world import load_map
    >>> m = load_map("examples/apartment.json", "paper")
    >>> known, count = known_poses(m, m.class_id("sofa"))   # as if the target were a sofa
    >>> count, [m.pose_ids[i] for i in known.nonzero().flatten().tolist()]
    (1, ['p00', 'p01', 'p02'])
"""

from __future__ import annotations

import math

import torch

from keys_rl.errors import KeysRLError
from keys_rl.world.maps.semantic_map import SemanticMap

__all__ = ["check_stays", "known_instance_scores", "known_poses", "position_of"]


def check_stays(value) -> float:
    """``value`` as a float if it is a probability, else a :class:`KeysRLError` that says so."""
    if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value) or not 0.0 <= value <= 1.0:
        raise KeysRLError(f"instance_stays {value!r} is invalid: expected a probability in [0, 1], e.g. 0.8.")
    return float(value)


def position_of(table, i: int) -> list[float] | None:
    """Row ``i`` of a map's positions (``pose_positions``, ``landmark_positions``) as a list; None: no positions, or a NaN row."""
    if table is None or bool(torch.isnan(table[i]).any()):
        return None
    return [float(x) for x in table[i]]


def known_poses(m: SemanticMap, cid: int) -> tuple[torch.Tensor, int]:
    """``(known [P] bool, count)``: the poses that see a landmark of class ``cid`` (a known instance of the
    target), and how many such landmarks some pose sees."""
    lm, pose = m.visibility
    hit = m.landmark_class_ids[lm] == cid
    known = torch.zeros(m.num_poses, dtype=torch.bool).index_fill_(0, pose[hit], True)
    return known, len(set(lm[hit].tolist()))


def known_instance_scores(probs: torch.Tensor, m: SemanticMap, cid: int, stays: float) -> torch.Tensor:
    r"""A learned or random policy's scores with the map's known instances of the target first.

    A pose that sees :math:`k_i` known instances scores :math:`1 - (1 - s)^{k_i}`, the probability that
    one is still there (:math:`s` = ``instance_stays``); every other pose keeps the policy's score times
    :math:`(1 - s)^K`, the chance that all :math:`K` known instances moved and the search goes on by the
    policy. :meth:`QueryResult.order` ranks the known-instance poses first.
    """
    lm, pose = m.visibility
    hit = (m.landmark_class_ids[lm] == cid).double()
    k = torch.zeros(m.num_poses, dtype=torch.float64).index_add_(0, pose, hit)
    known, count = known_poses(m, cid)
    miss = 1.0 - stays
    return torch.where(known, 1.0 - miss ** k, probs.double() * miss ** count).float()
