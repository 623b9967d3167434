"""Pieces for TorchRL's discrete value-based losses on :class:`~keys_rl.envs.SemanticMapEnv` (DQN, discrete SAC).

TorchRL's ``DQNLoss``, ``DiscreteSACLoss``, ``QValueActor`` and ``EGreedyModule`` take the env's action spec
(``action_space=env.action_spec``, :class:`~keys_rl.envs.NodeActionSpec`). What they need from keys_rl besides:
a Q-network (:func:`q_network`: the policy network's per-node scores read as action values), an actor whose
masked-out nodes have a finite log-probability (``make_actor(net, neg_inf=FINITE_NEG_INF)``: ``DiscreteSACLoss``
multiplies probabilities by log-probabilities, and ``0 * -inf`` is NaN), and a target entropy that a masked policy
can reach (:func:`reachable_entropy`). ``examples/custom_loop_dqn.py`` and ``examples/custom_loop_sac.py`` are the
loops written out (docs/algorithms.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from torch import Tensor

from keys_rl import keys as K
from keys_rl.nn import POLICY_IN_KEYS, MapReader, build_net

__all__ = ["q_network", "reachable_entropy"]


def q_network(model_cfg: Mapping, vectors: Tensor, out_key: str = "action_value") -> MapReader:
    """A ``TensorDictModule`` writing ``action_value [*, N]``: the network of ``model_cfg`` (``build_net``).

    Its per-node scores, the logits of the policy network, are read as Q-values; a ``QValueActor`` (with
    ``action_mask_key="action_mask"``) takes the best allowed node.

    Example:
        >>> import torch
        >>> from keys_rl import SemanticMapEnv
        >>> from keys_rl.world import class_vectors
        >>> env = SemanticMapEnv(batch_size=2, world={"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15})
        >>> q = q_network({"gcn_channels": [16], "mlp_channels": [16, 8]}, class_vectors(env.ontology.classes))
        >>> q(env.reset())["action_value"].shape == env.reset()["action_mask"].shape
        True
    """
    return MapReader(build_net(model_cfg, vectors), in_keys=list(POLICY_IN_KEYS), out_keys=[out_key])


def reachable_entropy(env, weight: float = 0.98) -> float:
    """A target entropy for ``DiscreteSACLoss`` that the env's masked policy can reach on every step.

    ``weight * log(n)`` with ``n`` the fewest nodes an ``action_mask`` of ``env`` allows: the poses of its smallest
    map less the ``budget - 1`` visited before an episode's last goal (with ``mask_visited``). TorchRL's ``"auto"``,
    ``0.98 * log(N)`` over all ``N`` node slots (landmarks and padding included), is above the entropy of any
    policy over the poses, so its temperature grows without bound.

    Args:
        env: a :class:`~keys_rl.envs.SemanticMapEnv`.
        weight: the share of the largest entropy (TorchRL's ``target_entropy_weight``).

    Example:
        >>> from keys_rl import SemanticMapEnv
        >>> env = SemanticMapEnv(world={"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15})
        >>> round(reachable_entropy(env), 3), round(0.98 * math.log(31), 3)
        (3.365, 3.365)
    """
    if env.fresh_layouts:
        poses = int(env.world.num_poses)
    else:
        poses = int(env.map_bank[K.POSE_MASK].sum(-1).min())
    fewest = max(1, poses - (env.budget - 1)) if env.mask_visited else poses
    return weight * math.log(fewest)
