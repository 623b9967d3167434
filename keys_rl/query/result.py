"""The answer of one query: every pose's score, what it means, and the rows a caller reads (:class:`QueryResult`)."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from keys_rl.world import SemanticMap

__all__ = ["MEANING", "QueryResult"]

#: what the score of each kind of policy means (shown by the CLI and the plot)
MEANING = {
    "learned": "probability of the first goal (softmax of the policy's logits over the poses)",
    "oracle": "probability that the pose sees an instance of {target} (hidden spawn model of environment {env_id})",
    "oracle_paper": "largest spawn probability of {target} at one landmark seen (hidden model of environment {env_id})",
    "random": "uniform over the poses",
}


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

    @property
    def meaning(self) -> str:
        return MEANING[self.kind].format(target=self.target, env_id=self.env_id)

    def order(self) -> torch.Tensor:
        """``[P]`` pose indices, best first (ties in map order)."""
        return torch.sort(-self.probabilities.double(), stable=True).indices

    def ranking(self, top: int | None = None) -> list[dict]:
        """The ranked poses: ``rank``, ``pose`` (id from the file), ``index``, ``probability``,
        ``room``, ``landmarks`` (``[{"id", "class"}]`` seen from the pose) and, for a learned
        policy, ``logit``."""
        m = self.map
        seen: list[list[int]] = [[] for _ in range(m.num_poses)]
        for j, i in m.visibility.t().tolist():
            seen[i].append(j)
        order = self.order().tolist()
        if top is not None:
            order = order[:top]
        out = []
        for r, i in enumerate(order, start=1):
            row = {
                "rank": r,
                "pose": m.pose_ids[i],
                "index": i,
                "probability": float(self.probabilities[i]),
                "room": m.pose_rooms[i] if m.pose_rooms else None,
                "landmarks": [{"id": m.landmark_ids[j], "class": m.landmark_classes[j]} for j in seen[i]],
            }
            if self.logits is not None:
                row["logit"] = float(self.logits[i])
            out.append(row)
        return out
