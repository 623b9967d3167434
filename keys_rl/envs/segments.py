r"""Geodesic distances on large pose graphs, from their junctions: :class:`SegmentDistances`.

A SLAM pose graph is mostly long chains of poses (the robot's trajectory) joined at a few
*junctions*: the poses whose degree is not 2 (loop closures, branches, the ends). Cut at
its junctions, the graph falls into *segments*, chains whose inner poses have degree 2
(a ring without any junction gets one, its first pose). A pose :math:`v` on a segment
with ends :math:`a_v, b_v`, length :math:`L_v`, at distance :math:`x_v` from :math:`a_v`
along it, leaves its segment through :math:`a_v` (after :math:`x_v`) or :math:`b_v` (after
:math:`L_v - x_v`); a junction is a segment of its own, of length 0. So the geodesic
distance of :func:`~keys_rl.envs.geometry.pose_distances` is

.. math::

    d(s, v) = \min\Big( [\sigma_s = \sigma_v] \, |x_s - x_v|, \;
        \min_{e \in \{a_s, b_s\}, \, f \in \{a_v, b_v\}} \delta_s(e) + D(e, f) + \delta_v(f) \Big),

with :math:`\sigma` the segment, :math:`\delta_v(f)` the distance along it from :math:`v`
to its end :math:`f`, and :math:`D` the distances between junctions: single-source
Dijkstra (:func:`~keys_rl.envs.geometry.dijkstra`) on the *junction graph* (junctions
joined by segments), run from a junction the first time a source next to it is asked
for, and cached. A loop closure adds at most two junctions, so a trajectory of thousands
of poses with tens of closures needs Dijkstra over about a hundred nodes per source; on a
mesh-like graph (most poses of degree 3 or more) nearly every pose is a junction and this
is plain single-source Dijkstra, cached per source. A chain (two junctions, one segment)
is the special case of :func:`~keys_rl.envs.geometry.chain_coordinates`.

Example:
    >>> import torch
    >>> from keys_rl.envs import pose_distances
    >>> from keys_rl.world import load_map
    >>> m = load_map("examples/apartment.json", "paper")
    >>> g = SegmentDistances(torch.ones(m.num_poses, dtype=torch.bool), *m.edges, m.edge_lengths)
    >>> torch.allclose(g.from_sources(torch.tensor([0, 5])), torch.stack([pose_distances(m, 0), pose_distances(m, 5)]))
    True
    >>> g.between(torch.tensor([0]), torch.tensor([5])).item() == pose_distances(m, 0)[5].item()
    True
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from keys_rl.envs.geometry import adjacency, dijkstra

__all__ = ["SegmentDistances"]

#: the most cached junction distances (float64 entries, 256 MiB) before the cache starts anew
MAX_CACHED = 2 ** 25


class SegmentDistances:
    """Exact geodesic distances between the poses of one pose graph (see the module docstring).

    Args:
        pose: ``[N]`` bool, the pose nodes (other nodes are at ``inf`` from everything).
        src, dst: ``[E]`` int64, the end nodes of the traversable edges (both poses).
        weight: ``[E]`` edge lengths (``>= 0``), or ``None``: 1 per edge (hops).

    Shapes:
        - :meth:`from_sources`: ``source [n]`` -> ``[n, N]`` float32.
        - :meth:`between`: ``src [n]``, ``dst [n]`` -> ``[n]`` float32.
    """

    def __init__(self, pose: Tensor, src: Tensor, dst: Tensor, weight: Tensor | None = None):
        N = pose.numel()
        keep = src != dst  # a self-loop never shortens a path
        a, b = src[keep].tolist(), dst[keep].tolist()
        w = [1.0] * len(a) if weight is None else weight[keep].double().tolist()
        self._pose = pose.bool().cpu()
        ends, offset, length, seg, junctions, segments = _cut(self._pose.tolist(), a, b, w)
        #: ``J``, the number of junctions
        self.num_junctions = len(junctions)
        self._end = torch.tensor(ends, dtype=torch.long).reshape(N, 2)  # [N, 2] junction index of both ends
        self._offset = torch.tensor(offset, dtype=torch.float64)  # [N] x_v
        self._rest = torch.tensor(length, dtype=torch.float64) - self._offset  # [N] L_v - x_v
        self._segment = torch.tensor(seg, dtype=torch.long)  # [N] segment id, -1 on junctions and non-poses
        jedges = [(ja, jb, L) for ja, jb, L in segments if ja != jb]  # a loop never shortens a path
        self._adj = adjacency(len(junctions), [e[0] for e in jedges], [e[1] for e in jedges], [e[2] for e in jedges])
        self._rows: dict[int, Tensor] = {}

    def _junction_rows(self, junction: Tensor) -> Tensor:
        """``[n, J]`` float64 distances from junctions ``junction [n]`` to every junction (cached Dijkstra)."""
        wanted = junction.unique().tolist()
        if (len(self._rows) + len(wanted)) * max(self.num_junctions, 1) > MAX_CACHED:
            self._rows.clear()
        for j in wanted:
            if j not in self._rows:
                self._rows[j] = torch.tensor(dijkstra(self._adj, j), dtype=torch.float64)
        table = torch.stack([self._rows[j] for j in wanted])
        return table[torch.searchsorted(torch.tensor(wanted), junction)]

    def _distances(self, source: Tensor, target: Tensor) -> Tensor:
        """``[n, K]`` float64 distances from nodes ``source [n]`` to nodes ``target [n, K]``."""
        near, far = self._junction_rows(self._end[source, 0]), self._junction_rows(self._end[source, 1])
        xs, rs = self._offset[source, None], self._rest[source, None]
        to_end = [torch.minimum(xs + near.gather(1, self._end[target, k]), rs + far.gather(1, self._end[target, k]))
                  for k in (0, 1)]  # from the source to each end junction of the target's segment
        d = torch.minimum(to_end[0] + self._offset[target], to_end[1] + self._rest[target])
        seg = self._segment[target]
        same = (seg == self._segment[source, None]) & (seg >= 0)
        d = torch.where(same, torch.minimum(d, (xs - self._offset[target]).abs()), d)
        return torch.where(self._pose[target] & self._pose[source, None], d, math.inf)

    def from_sources(self, source: Tensor) -> Tensor:
        """``[n, N]`` float32 distances from the pose nodes ``source [n]`` to every node (``inf``: no pose, unreachable)."""
        cpu = source.cpu()
        target = torch.arange(self._pose.numel()).expand(len(cpu), -1)
        return self._distances(cpu, target).float().to(source.device)

    def between(self, src: Tensor, dst: Tensor) -> Tensor:
        """``[n]`` float32 distances between the pose nodes ``src [n]`` and ``dst [n]``."""
        return self._distances(src.cpu(), dst.cpu()[:, None]).squeeze(1).float().to(src.device)


def _cut(pose: list, src: list, dst: list, weight: list) -> tuple:
    """The graph cut at its junctions: ``(ends [2N], offset [N], length [N], segment [N], junctions, segments)``,
    per node its segment's two end junctions, its offset along the segment, the segment's length and id; the
    junctions ``{node: index}`` and the segments ``[(end, end, length)]``."""
    N = len(pose)
    incident = [[] for _ in range(N)]
    for k, (a, b) in enumerate(zip(src, dst)):
        incident[a].append(k)
        incident[b].append(k)
    junction: dict[int, int] = {}
    ends, offset, length, seg = [0] * (2 * N), [0.0] * N, [0.0] * N, [-1] * N
    segments, used = [], [False] * len(src)

    def add(v):
        junction[v] = len(junction)
        ends[2 * v] = ends[2 * v + 1] = junction[v]

    def walk(j, k):  # from junction j along edge k to the next junction
        inner, x, v = [], weight[k], dst[k] if src[k] == j else src[k]
        used[k] = True
        while v not in junction:
            inner.append((v, x))
            k = incident[v][1] if incident[v][0] == k else incident[v][0]
            used[k] = True
            v = dst[k] if src[k] == v else src[k]
            x += weight[k]
        for u, xu in inner:
            ends[2 * u], ends[2 * u + 1], offset[u], length[u], seg[u] = junction[j], junction[v], xu, x, len(segments)
        segments.append((junction[j], junction[v], x))

    for v in range(N):
        if pose[v] and len(incident[v]) != 2:
            add(v)
    for v in list(junction) + [u for u in range(N) if pose[u] and len(incident[u]) == 2]:
        if v not in junction and seg[v] >= 0:
            continue  # an inner pose already on a segment
        if v not in junction:
            add(v)  # the first pose of a ring without junctions
        for k in incident[v]:
            if not used[k]:
                walk(v, k)
    return ends, offset, length, seg, junction, segments
