r"""Geometry on the pose graph of a map: geodesic distances, and which poses see which landmarks.

The robot moves along pose–pose edges only; a landmark–pose visibility link is not a
path (a landmark seen from two rooms does not join them). The distance from pose ``s``
to pose ``v`` is the length of the shortest pose path

.. math::

    d(s, v) = \min_{s = u_0, u_1, \ldots, u_k = v} \; \sum_{i=1}^{k} w(u_{i-1}, u_i),

where ``w`` is the edge length (:attr:`SemanticMap.edge_lengths
<keys_rl.world.maps.SemanticMap.edge_lengths>`, or a layout's ``edge_length``), or 1 on a
map without lengths (hops; the generator's maps). Unreachable poses are at ``inf``.

* :func:`pose_distances`: the reference, Dijkstra's algorithm with a binary heap
  (breadth-first search when every weight is 1), ``O((P + E) log P)`` per source in plain
  Python; :func:`shortest_path_to_any` the nearest of a set of poses.
* :func:`chain_coordinates`: on a *chain* (pose ``i`` joined to pose ``i + 1`` and nothing
  else: the generator's maps) :math:`d(i, j) = |x_i - x_j|`, with :math:`x` the cumulative
  edge length along the chain.
* :class:`~keys_rl.envs.segments.SegmentDistances`: any pose graph cut at its junctions,
  for distances from many sources on large maps.
* :func:`landmark_edges` and :func:`poses_seeing`: the (landmark, pose) visibility edges of
  a batch of layouts, and the poses that see a set of nodes.

Example:
    >>> import torch
    >>> from keys_rl.envs import pose_distances, shortest_path_to_any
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
from tensordict import TensorDict, TensorDictBase

from keys_rl import keys as K
from keys_rl.errors import KeysRLError
from keys_rl.world import SemanticMap, visible_from

__all__ = ["NearestTarget", "adjacency", "chain_coordinates", "check_weights", "dijkstra", "landmark_edges", "pose_distances",
           "poses_seeing", "shortest_path_to_any"]


class NearestTarget(NamedTuple):
    """Result of :func:`shortest_path_to_any`."""

    #: ``[...]`` float: distance to the nearest target pose (``inf`` if none is reachable)
    length: torch.Tensor
    #: ``[...]`` int64: its node index (the first one on ties), ``-1`` if none is reachable
    node: torch.Tensor


def adjacency(n: int, src: list, dst: list, weight: list | None = None) -> list[list[tuple[int, float]]]:
    """Adjacency lists ``adj[u] = [(v, w), ...]`` of the undirected graph on nodes ``[0, n)`` with edges
    ``(src[k], dst[k])`` of length ``weight[k]`` (1 without weights), for :func:`dijkstra`.

    Example:
        >>> adjacency(3, [0, 1], [1, 2], [2.0, 0.5])
        [[(1, 2.0)], [(0, 2.0), (2, 0.5)], [(1, 0.5)]]
    """
    adj = [[] for _ in range(n)]
    for k, (a, b) in enumerate(zip(src, dst)):
        w = 1.0 if weight is None else float(weight[k])
        adj[a].append((b, w))
        adj[b].append((a, w))
    return adj


def dijkstra(adj: list, source: int) -> list[float]:
    """Geodesic distances from ``source`` over :func:`adjacency` lists: Dijkstra's algorithm with a binary heap
    (breadth-first search when every length is 1); ``inf`` where unreachable.

    Example:
        >>> dijkstra(adjacency(4, [0, 1, 0], [1, 2, 2], [1.0, 1.0, 3.0]), 0)
        [0.0, 1.0, 2.0, inf]
    """
    dist = [math.inf] * len(adj)
    dist[source] = 0.0
    if all(w == 1.0 for row in adj for _, w in row):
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


def check_weights(weight: torch.Tensor, where: str) -> None:
    """Raises a :class:`~keys_rl.errors.KeysRLError` (naming ``where``) unless every edge length is finite and >= 0."""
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
    if not isinstance(graph, SemanticMap):
        raise KeysRLError(f"pose_distances takes a SemanticMap or a layout TensorDict, got {type(graph).__name__}.")
    P = graph.num_poses
    source = int(source)
    if not 0 <= source < P:
        raise KeysRLError(f"source pose index {source} is out of range: map {graph.name or graph.source!r} has {P} poses "
                          "(use SemanticMap.pose_index(id) to look an id up).")
    weight = None
    if graph.edge_lengths is not None:
        check_weights(graph.edge_lengths, f"map {graph.name or graph.source!r}")
        weight = graph.edge_lengths.tolist()
    src, dst = graph.edges.tolist() if graph.edges.numel() else ([], [])
    return torch.tensor(dijkstra(adjacency(P, src, dst, weight), source), dtype=torch.float32)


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
            check_weights(lengths[m][keep], f"layout row {m}")
            weight = lengths[m][keep].tolist()
        out[m] = torch.tensor(dijkstra(adjacency(N, src[keep].tolist(), dst[keep].tolist(), weight), s))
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


def chain_coordinates(layouts: TensorDictBase,
                      edge_length: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Coordinates along the pose chain, for maps whose pose graph is the chain ``0 - 1 - ... - (P-1)``.

    A layout is a *chain* when its pose nodes are the slots ``[0, P)``, edge slot ``k``
    (``k < P - 1``) joins poses ``k`` and ``k + 1`` (either orientation) and no other
    edge slot joins two poses: the generator's maps, and their exports. On a chain the
    geodesic distance is :math:`d(i, j) = |x_i - x_j|` with
    :math:`x_i = \sum_{k < i} w_k`, :math:`w_k` the length of edge slot ``k`` (1: hops).

    Args:
        layouts: ``[n]`` layouts (``pose_mask``, ``edge_index``, ``edge_mask``).
        edge_length: optional ``[n, E]`` edge lengths (default: 1 per edge).

    Returns:
        ``(coord, is_chain)``: ``coord [n, N]`` float32, :math:`x_i` on the pose slots of
        chain rows and NaN elsewhere (landmarks, padding, rows that are not chains);
        ``is_chain [n]`` bool.

    Example:
        >>> from keys_rl.world import Ontology
        >>> from keys_rl.world import WorldConfig, environment
        >>> lay, _ = environment(0, WorldConfig(), Ontology.load("paper"))
        >>> coord, chain = chain_coordinates(lay)
        >>> bool(chain[0]), coord[0, :3].tolist(), bool(coord[0, 1000:].isnan().all())
        (True, [0.0, 1.0, 2.0], True)
    """
    pose, edge_index, edge_mask = layouts[K.POSE_MASK], layouts[K.EDGE_INDEX], layouts[K.EDGE_MASK]
    n, N = pose.shape
    E = edge_mask.shape[-1]
    dev = pose.device
    P = pose.sum(1)
    src, dst = edge_index[:, 0], edge_index[:, 1]
    both = edge_mask & pose.gather(1, src) & pose.gather(1, dst)
    k = torch.arange(E, device=dev)
    in_chain = k < (P - 1)[:, None]
    lo, hi = torch.minimum(src, dst), torch.maximum(src, dst)
    slot_ok = ~in_chain | (both & (lo == k) & (hi == k + 1))
    chain = (pose == (torch.arange(N, device=dev) < P[:, None])).all(1) & slot_ok.all(1) & ~(both & ~in_chain).any(1)
    chain &= (P - 1) <= E
    width = max(int(P.max()) - 1, 0) if n else 0
    weight = torch.zeros(n, width, dtype=torch.float32, device=dev)
    take = min(width, E)
    w = torch.ones(n, take, device=dev) if edge_length is None else edge_length[:, :take].to(torch.float32)
    weight[:, :take] = torch.where(in_chain[:, :take], w, 0.0)
    coord = torch.zeros(n, N, dtype=torch.float32, device=dev)
    coord[:, 1:width + 1] = weight.cumsum(1)
    return torch.where(pose & chain[:, None], coord, math.nan), chain


def landmark_edges(layouts: TensorDict, capacity: int | None = None) -> TensorDict:
    """The (landmark, pose) visibility edges of ``layouts``, packed and oriented.

    Returns ``lm_src`` (landmark node), ``lm_dst`` (pose node) and ``lm_edge_mask``,
    each ``[n, capacity]`` (default capacity: the largest count in the batch). The env
    uses these for spawning and the oracles, which never need pose-pose edges.
    """
    src, dst = layouts[K.EDGE_INDEX].unbind(1)
    pose = layouts[K.POSE_MASK]
    src_pose, dst_pose = pose.gather(1, src), pose.gather(1, dst)
    keep = layouts[K.EDGE_MASK] & (src_pose != dst_pose)
    lm, ps = torch.where(src_pose, dst, src), torch.where(src_pose, src, dst)
    count = keep.sum(1)
    cap = max(int(count.max()), 1) if capacity is None else capacity
    slot = torch.where(keep, keep.cumsum(1) - 1, cap)
    out = torch.zeros(2, lm.shape[0], cap + 1, dtype=torch.long, device=lm.device)
    out[0].scatter_(1, slot, lm)
    out[1].scatter_(1, slot, ps)
    mask = torch.arange(cap, device=lm.device) < count[:, None]
    return TensorDict(
        {"lm_src": out[0, :, :cap] * mask, "lm_dst": out[1, :, :cap] * mask, "lm_edge_mask": mask},
        batch_size=layouts.batch_size,
    )


def poses_seeing(layouts: TensorDictBase, node_flag: torch.Tensor) -> torch.Tensor:
    """``[n, N]`` bool: the pose sees at least one landmark whose ``node_flag [n, N]`` is set.

    ``layouts`` must carry the packed edges of :func:`landmark_edges`
    (:func:`~keys_rl.world.visibility.visible_from` from the landmark ends to the pose ends).
    """
    return visible_from(node_flag, layouts["lm_src"], layouts["lm_dst"], layouts["lm_edge_mask"])
