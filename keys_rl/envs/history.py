r"""What the robot has seen so far, as per-node features: the :class:`HistoryFeatures` transform.

:class:`~keys_rl.envs.SemanticMapEnv` observes the map, the target and the ``action_mask``; a
policy that reads only those cannot tell a landmark it has already ruled out from one it has
not. :class:`HistoryFeatures` adds one observation, ``history [B, N, F]`` float
(:data:`HISTORY_FEATURES`, ``F = 3``), computed from the observations and the actions alone:

* ``visited``: 1 at every pose chosen in this episode;
* ``checked``: 1 at every landmark seen from a visited pose (it holds no target: had it held
  one, the episode would have ended);
* ``distance``: the geodesic distance from the robot's current pose to each pose, divided by
  the largest such distance in the row (so in ``[0, 1]``; 0 at landmarks, padding and before
  the robot is anywhere). Only with ``distance=True`` on an env that measures paths (a
  ``start_pose``, a ``travel_cost`` or ``track_path``); otherwise the column is 0, so ``F``
  and a network that reads the features stay the same either way. With ``window=R`` (hops, or
  the layout's edge lengths) the column is instead the *nearness* ``1 - d / R`` of the poses
  closer than ``R`` (1 at the current pose), 0 at every other node: only the few poses near the
  robot are nonzero, so the fast network's history shortcut (:mod:`keys_rl.nn.history_delta`)
  recomputes only their neighbourhoods, where the full column touches every pose.

``visited`` and ``checked`` are 0 after a reset (rows the ``_reset`` mask leaves alone keep
theirs). ``make_env`` appends the transform when the env config sets ``history: true``
(``history_distance: true`` for the third column, ``history_window: R`` for its local form); a network built with ``model.history=true``
concatenates the features to its node inputs (:class:`~keys_rl.nn.GCNPolicyNet`).

Example:
    >>> from torchrl.envs import TransformedEnv
    >>> from keys_rl import SemanticMapEnv
    >>> env = TransformedEnv(SemanticMapEnv(batch_size=2, seed=0), HistoryFeatures())
    >>> td = env.rollout(3, break_when_any_done=False)
    >>> td["next", "history"].shape
    torch.Size([2, 3, 1500, 3])
    >>> td["next", "history"][:, 0, :, 0].sum(-1).tolist()  # one visited pose after the first step
    [1.0, 1.0]
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

from keys_rl import keys as K
from keys_rl.envs.geometry import landmark_edges
from keys_rl.errors import KeysRLError
from keys_rl.world import visible_from

__all__ = ["HISTORY_FEATURES", "NUM_HISTORY_FEATURES", "HistoryFeatures"]

#: the columns of ``history``, in order
HISTORY_FEATURES = ("visited", "checked", "distance")
NUM_HISTORY_FEATURES = len(HISTORY_FEATURES)


def _current_pose_distances(env, like: torch.Tensor, window: float | None = None) -> torch.Tensor:
    """``[B, N]`` ``distance`` column: geodesic distance from each row's current pose, over the row's largest.

    Reads the path state of a :class:`~keys_rl.envs.SemanticMapEnv` that measures paths. With
    ``window`` the nearness ``1 - d / window`` where ``d < window``, 0 elsewhere (module docstring).
    """
    state = getattr(env, "_state", None)
    if not getattr(env, "_paths", False) or state is None:
        raise KeysRLError("HistoryFeatures(distance=True) needs a SemanticMapEnv that measures paths. Fix: build it "
                          "with track_path=True (or a start_pose / travel_cost), or set env.history_distance=false.")
    pos = state["position"]
    d = env._lengths.distances(state["pose_coord"], state["bank"], pos.clamp_min(0))
    known = torch.isfinite(d) & (pos >= 0)[:, None]
    if window is not None:
        return torch.where(known, (1.0 - d / window).clamp_min(0.0), 0.0).to(like.dtype)
    d = torch.where(known, d, 0.0).to(like.dtype)
    return d / d.amax(-1, keepdim=True).clamp_min(1e-12)


class HistoryFeatures(Transform):
    """Writes ``history [B, N, 3]`` (:data:`HISTORY_FEATURES`) into every reset and step (module docstring).

    Args:
        distance: fill the ``distance`` column (needs a parent :class:`~keys_rl.envs.SemanticMapEnv`
            that measures paths); False leaves it 0.
        window: with ``distance``, the local form: the nearness ``1 - d / window`` of the poses closer
            than ``window`` (geodesic units: hops, or the layout's edge lengths), 0 elsewhere; None
            (default): the distance over the row's largest at every pose.
        out_key: the observation's key (default ``"history"``).

    Shapes:
        - **reads:** ``action [B]``, ``pose_mask [B, N]``, its own ``history`` of the step before, and the
          parent env's packed visibility edges (without a :class:`~keys_rl.envs.SemanticMapEnv` parent:
          ``edge_index [B, 2, E]`` and ``edge_mask [B, E]`` of the observation)
        - **writes:** ``history [B, N, 3]`` float32
    """

    def __init__(self, distance: bool = False, out_key: str = K.HISTORY, window: float | None = None):
        super().__init__(in_keys=[], out_keys=[out_key])
        if window is not None and not (distance and float(window) > 0):
            raise KeysRLError(f"HistoryFeatures(window={window!r}) needs distance=True and a window > 0 (geodesic units, "
                              "e.g. hops). Fix: set env.history_distance=true and env.history_window to a positive "
                              "number, or env.history_window=null.")
        self.distance, self.out_key = bool(distance), out_key
        self.window = None if window is None else float(window)

    def _distances(self, like: torch.Tensor) -> torch.Tensor:
        if not self.distance:
            return torch.zeros_like(like)
        return _current_pose_distances(self.parent.base_env, like, self.window)

    def _landmark_edges(self, next_tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(lm_src, lm_dst, lm_edge_mask)`` of the rows' maps: those the parent
        :class:`~keys_rl.envs.SemanticMapEnv` keeps for the episodes it plays
        (:attr:`~keys_rl.envs.SemanticMapEnv.visibility_edges`), else packed from the observation
        (:func:`~keys_rl.envs.landmark_edges`: a transform without a parent, or another env)."""
        env = getattr(getattr(self, "parent", None), "base_env", None)
        edges = getattr(env, "visibility_edges", None)
        if edges is None or edges.batch_size != next_tensordict.batch_size:
            edges = landmark_edges(next_tensordict.select(*K.GEOMETRY_KEYS))
        return edges["lm_src"], edges["lm_dst"], edges["lm_edge_mask"]

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        pose = tensordict_reset.get(K.POSE_MASK)
        zeros = torch.zeros(pose.shape, dtype=torch.float32, device=pose.device)
        fresh = torch.stack([zeros, zeros, self._distances(zeros)], -1)
        old = None if tensordict is None else tensordict.get(self.out_key, None)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if old is not None and reset is not None:  # partial reset: the other rows keep their history
            fresh = torch.where(reset.reshape(-1, 1, 1), fresh, old)
        tensordict_reset.set(self.out_key, fresh)
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        old = tensordict.get(self.out_key)
        action = tensordict.get(K.ACTION).reshape(-1)
        pose_mask = next_tensordict.get(K.POSE_MASK)
        visited = old[..., 0].scatter(1, action[:, None], 1.0) * pose_mask
        src, dst, emask = self._landmark_edges(next_tensordict)
        checked = visible_from(visited.bool(), dst, src, emask).to(old.dtype)  # seen from a visited pose
        next_tensordict.set(self.out_key, torch.stack([visited, checked, self._distances(visited)], -1))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        shape = observation_spec[K.POSE_MASK].shape
        observation_spec[self.out_key] = Bounded(0.0, 1.0, shape=(*shape, NUM_HISTORY_FEATURES), dtype=torch.float32,
                                                 device=observation_spec.device)
        return observation_spec

    def extra_repr(self) -> str:
        return f"distance={self.distance}" + ("" if self.window is None else f", window={self.window:g}")
