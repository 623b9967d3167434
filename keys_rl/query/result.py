"""The answer of one query: every pose's score, what it means, and the rows a caller reads (:class:`QueryResult`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from keys_rl.world import SemanticMap
from keys_rl.world.known import position_of

__all__ = ["KNOWN_MEANING", "MEANING", "QueryResult"]

#: what the score of each kind of policy means (shown by the CLI and the plot)
MEANING = {
    "learned": "probability of the first goal (softmax of the policy's logits over the poses)",
    "oracle": "probability that the pose sees an instance of {target} (hidden spawn model of environment {env_id})",
    "oracle_paper": "largest spawn probability of {target} at one landmark seen (hidden model of environment {env_id})",
    "random": "uniform over the poses",
}
#: what the scores mean where the map holds a known instance of the target (by whether the policy is an oracle)
KNOWN_MEANING = {False: "; first the poses that see a known instance of {target}: probability that it is still there "
                        "(instance_stays={s}), the rest times the chance that every known instance moved",
                 True: "; a known instance of {target} holds it with instance_stays={s}"}


@dataclass
class QueryResult:
    """The scores of one query.

    Attributes:
        map (SemanticMap): the map, its class table extended with the target if needed.
        target (str): the target as it appears in the class table.
        target_id (int): its row in ``map.classes``.
        kind (str): ``"learned"``, ``"oracle"``, ``"oracle_paper"`` or ``"random"``.
        policy (str): a description (checkpoint path or baseline name).
        probabilities (Tensor): ``[P]`` float32 score of every pose (pose order of the map).
        logits (Tensor | None): ``[P]`` the learned policy's logits, else None.
        env_id (int | None): environment id of the oracles' hidden spawn model.
        target_status (str): ``"training target"``, ``"unseen target"`` (the ontology's
            held-out targets), ``"ontology class"`` (a furniture class) or
            ``"new word"`` (appended to the class table).
    """

    map: SemanticMap
    target: str
    target_id: int
    kind: str
    policy: str
    probabilities: torch.Tensor
    logits: torch.Tensor | None = None
    env_id: int | None = None
    target_status: str = ""
    known: torch.Tensor | None = None
    instance_stays: float | None = None

    @property
    def meaning(self) -> str:
        text = MEANING[self.kind].format(target=self.target, env_id=self.env_id)
        if self.known is None or not bool(self.known.any()) or not self.instance_stays:
            return text
        return text + KNOWN_MEANING[self.kind in ("oracle", "oracle_paper")].format(target=self.target,
                                                                                    s=self.instance_stays)

    def order(self) -> torch.Tensor:
        """``[P]`` pose indices, best first (ties in map order); a learned or random policy's known-instance
        poses (:func:`~keys_rl.world.known.known_instance_scores`) first."""
        score = -self.probabilities.double()
        if self.known is not None and self.kind in ("learned", "random") and (self.instance_stays or 0.0) > 0:
            score = score - 2.0 * self.known.double()  # (probabilities are in [0, 1])
        return torch.sort(score, stable=True).indices

    def ranking(self, top: int | None = None) -> list[dict]:
        """The ranked poses (the rows of ``query --json``'s stable schema, docs/real_maps.md): ``rank``,
        ``pose`` (id from the file), ``index``, ``position`` (the pose's coordinates, or None),
        ``probability``, ``known_instance`` (the pose sees a landmark of the target's class),
        ``room``, ``landmarks`` (``[{"id", "class", "position", "known_instance"}]`` seen from the
        pose) and, for a learned policy, ``logit``."""
        m = self.map
        seen: list[list[int]] = [[] for _ in range(m.num_poses)]
        for j, i in m.visibility.t().tolist():
            seen[i].append(j)
        order = self.order().tolist()
        if top is not None:
            order = order[:top]
        known_lm = (m.landmark_class_ids == self.target_id).tolist()
        out = []
        for r, i in enumerate(order, start=1):
            row = {
                "rank": r,
                "pose": m.pose_ids[i],
                "index": i,
                "position": position_of(m.pose_positions, i),
                "probability": float(self.probabilities[i]),
                "known_instance": bool(self.known[i]) if self.known is not None else False,
                "room": m.pose_rooms[i] if m.pose_rooms else None,
                "landmarks": [{"id": m.landmark_ids[j], "class": m.landmark_classes[j],
                               "position": position_of(m.landmark_positions, j), "known_instance": known_lm[j]}
                              for j in seen[i]],
            }
            if self.logits is not None:
                row["logit"] = float(self.logits[i])
            out.append(row)
        return out
