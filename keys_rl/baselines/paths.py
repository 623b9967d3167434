r"""Path-aware baselines: oracles that weigh the chance of finding the target against the walk to get there.

The exact oracle (:class:`~keys_rl.baselines.OraclePolicy`) goes to the most likely pose wherever
it is, so it finds the target in few goals but walks far (its SPL on the paper's env 0 is about
0.2, ``docs/results.md``). :class:`TravelOraclePolicy` (``"oracle_travel"``) knows the same exact
posterior ``oracle_prob`` and is greedy on probability per distance travelled,

.. math::
    a = \arg\max_{i \in \text{allowed}} \frac{p_i}{d(u, i) + \lambda},

with :math:`p_i` the posterior that pose :math:`i` sees the target, :math:`d(u, i)` the
geodesic distance from the current pose :math:`u` (``current_pose``; every pose is at distance
0 before the first goal when there is no start pose) and :math:`\lambda` (``scale``, in the
map's length unit) how much a nearby but unlikely pose is discounted: :math:`\lambda \to \infty`
is the exact oracle, :math:`\lambda \to 0` walks to the nearest pose with any chance.

It needs ``SemanticMapEnv(privileged=True, track_path=True)`` (``python -m keys_rl.evaluate``
tracks paths by default); distances come from the observed map (chain coordinates on the
generator's maps, :func:`~keys_rl.envs.pose_distances` on others).

Example:
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.baselines import make_baseline
    >>> env = SemanticMapEnv(batch_size=4, privileged=True, track_path=True, start_pose="random", seed=0)
    >>> td = env.rollout(10, make_baseline("oracle_travel"), break_when_any_done=True)
    >>> bool(td["next", "distance"].ge(0).all())
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

from keys_rl import keys as K
from keys_rl.envs import chain_coordinates, pose_distances
from keys_rl.errors import ConfigError
from keys_rl.baselines.greedy import GreedyMaskedPolicy

__all__ = ["TravelOraclePolicy", "current_distances"]



def current_distances(tensordict: TensorDictBase) -> torch.Tensor:
    """``[B, N]`` geodesic distance from each row's ``current_pose`` to every node (``inf``: not a pose; 0 for
    every pose of a row whose robot is nowhere yet, ``current_pose`` -1), from the observed map.

    Example:
        >>> from keys_rl import SemanticMapEnv
        >>> td = SemanticMapEnv(batch_size=2, track_path=True, start_pose=5).reset()
        >>> current_distances(td)[:, 3:8].tolist()
        [[2.0, 1.0, 0.0, 1.0, 2.0], [2.0, 1.0, 0.0, 1.0, 2.0]]
    """
    pose = tensordict.get(K.CURRENT_POSE, None)
    if pose is None:
        raise ConfigError("track_path", False, "true: a path-aware policy reads current_pose",
                          "build the env with track_path=True (python -m keys_rl.evaluate does, unless eval.path=false)")
    maps = tensordict.select(*K.GEOMETRY_KEYS, *([K.EDGE_LENGTH] if K.EDGE_LENGTH in tensordict.keys() else []))
    coord, chain = chain_coordinates(maps, maps.get(K.EDGE_LENGTH, None))
    src = pose.clamp_min(0)
    d = (coord - coord.gather(1, src[:, None])).abs().nan_to_num(nan=torch.inf)
    other = (~chain).nonzero().squeeze(-1)
    if other.numel():  # maps that are no chain: a graph search per row
        d[other] = pose_distances(maps[other], src[other])
    return torch.where((pose < 0)[:, None] & tensordict.get(K.POSE_MASK), 0.0, d)


class TravelOraclePolicy(GreedyMaskedPolicy):
    r"""Greedy on ``oracle_prob / (distance + scale)`` over ``action_mask`` (module docstring); random tie-breaking.

    Args:
        seed: seed of the tie-breaking generator.
        scale: :math:`\lambda`, added to every distance (the map's length unit: hops on generated maps).
        atol: relative score differences within ``atol`` count as ties.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict({"action_mask": torch.tensor([[False, True, True]]), "current_pose": torch.tensor([0]),
        ...                  "oracle_prob": torch.tensor([[0.0, 0.5, 0.5]]), "pose_mask": torch.ones(1, 3).bool(),
        ...                  "edge_index": torch.tensor([[[0, 1], [1, 2]]]), "edge_mask": torch.ones(1, 2).bool()}, [1])
        >>> TravelOraclePolicy()(td)["action"].item()  # equally likely: the nearer one
        1
    """

    name = "oracle_travel"
    relative_ties = True  # the scores shrink with the distance: an absolute atol would tie far poses

    def __init__(self, seed: int = 0, scale: float = 2.0, atol: float = 1e-6):
        super().__init__(K.ORACLE_PROB, seed, atol)
        if not float(scale) > 0:
            raise ConfigError("scale", scale, "a positive length", "e.g. scale=2")
        self.scale = float(scale)
        self.in_keys = [*self.in_keys, K.CURRENT_POSE, *K.GEOMETRY_KEYS]

    def scores(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``[B, N]`` float: ``oracle_prob / (distance from the current pose + scale)``."""
        return super().scores(tensordict) / (current_distances(tensordict) + self.scale)

    def extra_repr(self) -> str:
        return f"scale={self.scale}, seed={self.seed}"

