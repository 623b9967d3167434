r"""Geodesic distances on the pose graph of a map.

The robot moves along pose–pose edges only; a landmark–pose visibility link is not a
path (a landmark seen from two rooms does not join them). The distance from pose ``s``
to pose ``v`` is the length of the shortest pose path

.. math::

    d(s, v) = \min_{s = u_0, u_1, \ldots, u_k = v} \; \sum_{i=1}^{k} w(u_{i-1}, u_i),

where ``w`` is the edge length (:attr:`SemanticMap.edge_lengths
<keys_rl.world.maps.SemanticMap.edge_lengths>`, or a layout's ``edge_length``), or 1 on a
map without lengths (hops; the generator's maps). Unreachable poses are at ``inf``.
Dijkstra's algorithm with a binary heap (breadth-first search when every weight is 1),
``O((P + E) log P)`` per source in plain Python: a few milliseconds for a 1000-pose map.

Example:
    >>> import torch
    >>> from keys_rl.envs.graph import pose_distances, shortest_path_to_any
    >>> from keys_rl.world import load_map
    >>> m = load_map("examples/apartment.json", "paper")
    >>> d = pose_distances(m, m.pose_index("p00"))          # [P] metres from pose p00
    >>> sees_fridge = torch.zeros(m.num_poses, dtype=torch.bool)
    >>> sees_fridge[m.visibility[1, m.visibility[0] == m.landmark_index("fridge")]] = True
    >>> shortest_path_to_any(d, sees_fridge)                 # the nearest pose that sees it
    NearestTarget(length=tensor(10.5500), node=tensor(10))
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from typing import NamedTuple

import torch
from tensordict import TensorDictBase

from keys_rl import keys as K
from keys_rl.errors import KeysRLError

__all__ = ["NearestTarget", "pose_distances", "shortest_path_to_any"]


class NearestTarget(NamedTuple):
    """Result of :func:`shortest_path_to_any`."""

    #: ``[...]`` float: distance to the nearest target pose (``inf`` if none is reachable)
    length: torch.Tensor
    #: ``[...]`` int64: its node index (the first one on ties), ``-1`` if none is reachable
    node: torch.Tensor


def _shortest(n: int, src: list, dst: list, weight: list | None, source: int) -> list:
    adj = [[] for _ in range(n)]
    for k, (a, b) in enumerate(zip(src, dst)):
        w = 1.0 if weight is None else weight[k]
        adj[a].append((b, w))
        adj[b].append((a, w))
    dist = [math.inf] * n
    dist[source] = 0.0
    if weight is None or all(w == 1.0 for w in weight):
        queue = deque([source])
        while queue:
            u = queue.popleft()
            for v, _ in adj[u]:
                if dist[v] == math.inf:
                    dist[v] = dist[u] + 1.0
                    queue.append(v)
        return dist
    heap = [(0.0, source)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for v, w in adj[u]:
            if d + w < dist[v]:
                dist[v] = d + w
                heapq.heappush(heap, (d + w, v))
    return dist


def _check_weights(weight: torch.Tensor, where: str) -> None:
    if weight.numel() and (~torch.isfinite(weight) | (weight < 0)).any():
        bad = float(weight[~torch.isfinite(weight) | (weight < 0)][0])
        raise KeysRLError(f"{where}: edge lengths must be finite and >= 0, found {bad}.")


def pose_distances(graph, source) -> torch.Tensor:
    """Geodesic distances from a source pose to every pose (edge lengths, or hops).

    Args:
        graph: a :class:`~keys_rl.world.maps.SemanticMap`, or a layout / observation
            TensorDict (``pose_mask``, ``edge_index``, ``edge_mask`` and optionally
            ``edge_length``; any batch size ``S``). Only edges between two pose nodes are
            travelled.
        source: the source pose: its pose index for a map; for a layout its node index,
            an int (the same for every row) or an int64 tensor of shape ``S``.

    Returns:
        float32 distances, ``inf`` where unreachable (and on non-pose slots of a layout).

    Shapes:
        - SemanticMap: source ``int`` -> ``[P]`` (pose ``i`` = node ``i``).
        - layout with batch size ``S``, ``N`` node slots: source ``int`` or ``S`` ->
          ``[*S, N]``, indexed like the layout's nodes (and the env's actions).

    Raises:
        KeysRLError: the source is not a pose, or a length is negative or not finite.

    Example:
        >>> from keys_rl.world import load_map
        >>> m = load_map("examples/apartment.json", "paper")
        >>> td = m.to_layout()
        >>> torch.equal(pose_distances(td, 0)[0, : m.num_poses], pose_distances(m, 0))
        True
    """
    if isinstance(graph, TensorDictBase):
        return _layout_distances(graph, source)
    from keys_rl.world import SemanticMap

    if not isinstance(graph, SemanticMap):
        raise KeysRLError(f"pose_distances takes a SemanticMap or a layout TensorDict, got {type(graph).__name__}.")
    P = graph.num_poses
    source = int(source)
    if not 0 <= source < P:
        raise KeysRLError(f"source pose index {source} is out of range: map {graph.name or graph.source!r} has {P} poses "
                          "(use SemanticMap.pose_index(id) to look an id up).")
    weight = None
    if graph.edge_lengths is not None:
        _check_weights(graph.edge_lengths, f"map {graph.name or graph.source!r}")
        weight = graph.edge_lengths.tolist()
    src, dst = graph.edges.tolist() if graph.edges.numel() else ([], [])
    return torch.tensor(_shortest(P, src, dst, weight, source), dtype=torch.float32)


def _layout_distances(layout: TensorDictBase, source) -> torch.Tensor:
    shape = layout.batch_size
    pose = layout[K.POSE_MASK].reshape(-1, layout[K.POSE_MASK].shape[-1]).cpu()
    M, N = pose.shape
    edge_index = layout[K.EDGE_INDEX].reshape(M, 2, -1).cpu()
    edge_mask = layout[K.EDGE_MASK].reshape(M, -1).cpu()
    lengths = layout[K.EDGE_LENGTH].reshape(M, -1).cpu() if K.EDGE_LENGTH in layout.keys() else None
    source = torch.as_tensor(source, dtype=torch.long).cpu()
    try:
        source = source.expand(shape).reshape(M)
    except RuntimeError:
        raise KeysRLError(f"source has shape {list(source.shape)}; expected an int or the layout batch size {list(shape)}.") from None
    out = torch.full((M, N), math.inf, dtype=torch.float32)
    for m in range(M):
        s = int(source[m])
        if not (0 <= s < N and pose[m, s]):
            raise KeysRLError(f"source node {s} (row {m}) is not a pose node of the layout; pick a node with pose_mask True.")
        src, dst = edge_index[m]
        keep = edge_mask[m] & pose[m, src] & pose[m, dst]
        weight = None
        if lengths is not None:
            _check_weights(lengths[m][keep], f"layout row {m}")
            weight = lengths[m][keep].tolist()
        out[m] = torch.tensor(_shortest(N, src[keep].tolist(), dst[keep].tolist(), weight, s))
    return out.reshape(*shape, N).to(layout[K.POSE_MASK].device)


def shortest_path_to_any(dist: torch.Tensor, targets_mask: torch.Tensor) -> NearestTarget:
    """The nearest target pose: ``min`` of ``dist`` over ``targets_mask``.

    With ``dist`` from :func:`pose_distances` and ``targets_mask`` the poses that see the
    target, ``length`` is the shortest-path term of an SPL score (Anderson et al., 2018,
    on the pose graph).

    Args:
        dist: ``[..., N]`` distances (``inf`` = unreachable).
        targets_mask: ``[..., N]`` bool, the target nodes.

    Returns:
        :class:`NearestTarget` ``(length [...], node [...])``; ``inf`` and ``-1`` in rows
        with no reachable target.

    Example:
        >>> dist, mask = torch.tensor([0.0, 2.0, 1.0, math.inf]), torch.tensor([False, True, True, True])
        >>> shortest_path_to_any(dist, mask)
        NearestTarget(length=tensor(1.), node=tensor(2))
    """
    if dist.shape != targets_mask.shape:
        raise KeysRLError(f"dist {list(dist.shape)} and targets_mask {list(targets_mask.shape)} must have the same shape.")
    length, node = torch.where(targets_mask.bool(), dist, math.inf).min(-1)
    return NearestTarget(length, torch.where(torch.isinf(length), -1, node))
