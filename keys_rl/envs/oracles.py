"""The privileged part of :class:`~keys_rl.envs.SemanticMapEnv`'s state and observations: the oracles' scores.

Each privileged key (:data:`keys_rl.keys.PRIVILEGED_KEYS`) is computed only when asked for
(``SemanticMapEnv(privileged=...)``); none draws a random number, so the episodes are the
same with or without them.

* ``oracle_prob``: the exact posterior (:func:`keys_rl.world.oracle_prob`), the landmarks
  seen from visited poses (``checked``) known empty;
* ``oracle_paper``: the paper's most likely single landmark, fixed within an episode;
* ``oracle_static``: ``oracle_prob`` of the first step, fixed within an episode;
* ``oracle_blind``: the target-blind posterior (:func:`keys_rl.world.search.blind_scores`).
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from keys_rl import keys as K
from keys_rl.world import SpawnSampler, oracle_paper, oracle_prob
from keys_rl.world.search import blind_scores, blind_weights

__all__ = ["ORACLE_STATE", "blind_state", "oracle_scores", "oracle_state"]

#: the state entries below that no step changes (a partial step leaves them as they are)
ORACLE_STATE = ("edge_prob", "edge_log_miss", "paper_score", "static_score", "blind_log_miss", "blind_weight")


def oracle_state(keys: tuple[str, ...], layouts: TensorDict, prob: torch.Tensor) -> dict:
    """The oracles' state of new episodes: per landmark -> pose edge ``P(target at its landmark)`` and
    ``log(1 - P)``, no landmark checked yet, and the scores fixed within an episode.

    Args:
        keys: the privileged keys asked for.
        layouts: ``[n]`` layouts with the packed edges of :func:`~keys_rl.envs.landmark_edges`.
        prob: ``[n, N]`` ``P(target | node)`` of the episodes' targets.
    """
    N = prob.shape[-1]
    edge_prob = prob.gather(1, layouts["lm_src"]) * layouts["lm_edge_mask"]
    state = {"edge_prob": edge_prob, "edge_log_miss": torch.log1p(-edge_prob),
             "checked": torch.zeros(prob.shape, dtype=torch.bool, device=prob.device)}
    if K.ORACLE_PAPER in keys:
        state["paper_score"] = oracle_paper(edge_prob, layouts["lm_dst"], N)
    if K.ORACLE_STATIC in keys:  # the first step's exact posterior, kept
        state["static_score"] = oracle_prob(state["edge_log_miss"], layouts["lm_dst"], N)
    return state


def blind_state(spawner: SpawnSampler, bank: torch.Tensor, layouts: TensorDict) -> dict:
    """The target-blind oracle's state of new episodes: every target's ``log(1 - P(target | node))`` and
    :func:`~keys_rl.world.search.blind_weights` (``bank [n]``: the rows' indices in the env's ids)."""
    prob, presence = spawner.target_probs(bank, layouts)
    return {"blind_log_miss": torch.log1p(-prob), "blind_weight": blind_weights(presence)}


def oracle_scores(keys: tuple[str, ...], s: TensorDict) -> dict:
    """The privileged observations ``keys`` of state ``s``."""
    out = {}
    if K.ORACLE_PROB in keys:  # (every edge ends at a pose: landmarks get 0)
        open_ = (~s["checked"]).gather(1, s["lm_src"]).view(torch.uint8)
        out[K.ORACLE_PROB] = oracle_prob(s["edge_log_miss"] * open_, s["lm_dst"], s["checked"].shape[-1])
    if K.ORACLE_PAPER in keys:
        out[K.ORACLE_PAPER] = s["paper_score"]
    if K.ORACLE_STATIC in keys:
        out[K.ORACLE_STATIC] = s["static_score"]
    if K.ORACLE_BLIND in keys:
        out[K.ORACLE_BLIND] = blind_scores(s["blind_log_miss"], s["blind_weight"], s["lm_src"], s["lm_dst"],
                                           s["lm_edge_mask"], s["checked"])
    return out
