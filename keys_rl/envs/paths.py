r"""Path lengths of the env's episodes: geodesic distances looked up, never searched per step.

The robot moves along pose–pose edges, and a move from pose ``u`` to the next goal ``v``
travels the geodesic distance :math:`d(u, v)` of
:func:`~keys_rl.envs.geometry.pose_distances` (edge lengths of a layout's
``edge_length``, else hops). :class:`PathLengths` gives the same distances from tables
built before the episodes:

* a *chain* layout (the generator's maps, and every layout whose pose–pose edges are
  exactly the chain ``(i, i+1)`` over pose slots ``[0, P)``) uses the coordinate along
  the chain, :math:`d(i, j) = |x_i - x_j|` (:func:`~keys_rl.envs.geometry.chain_coordinates`):
  an ``[N]`` row per map, no matrix;
* any other fixed layout (a map file: doors, loop closures) is cut at its junctions
  (:class:`~keys_rl.envs.segments.SegmentDistances`): distances from the poses an episode
  needs (its start pose and each goal) come from single-source Dijkstra on the junction
  graph, computed on demand and cached per layout and junction, so a SLAM map of
  thousands of poses needs neither an all-pairs table nor its cubic cost; identical
  layouts (one map file for many ids) share one graph.

Fresh layouts must be chains (the generator's always are).

Example:
    >>> import torch
    >>> from keys_rl.envs import pose_distances
    >>> from keys_rl.world import load_map
    >>> lay = load_map("examples/apartment.json", "paper").to_layout()   # doors make it no chain
    >>> lengths = PathLengths(lay, lay["edge_length"], env_ids=[0])
    >>> bank = torch.zeros(1, dtype=torch.long)
    >>> d = lengths.distances(lengths.coordinates(lay, bank), bank, torch.tensor([0]))
    >>> torch.allclose(d, pose_distances(lay, 0))  # (float32 sums in another order)
    True
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor

from keys_rl import keys as K
from keys_rl.envs.geometry import chain_coordinates, check_weights
from keys_rl.envs.segments import SegmentDistances
from keys_rl.errors import KeysRLError
from keys_rl.masks import masked_max, uniform_choice

__all__ = ["PathLengths"]


class PathLengths:
    """Geodesic distances between the poses of the env's layouts: :func:`pose_distances`, up to float rounding.

    Args:
        layouts: ``[M]`` the fixed layouts of the env's bank (``pose_mask``, ``edge_index``,
            ``edge_mask``), or ``None``: fresh layouts, given with every new episode.
        edge_length: optional ``[M, E]`` edge lengths of the fixed layouts (default: hops).
        env_ids: the bank's environment ids (for messages).

    Raises:
        KeysRLError: a fixed layout that is no chain has poses that cannot be reached.
    """

    def __init__(self, layouts: TensorDictBase | None = None, edge_length: Tensor | None = None, env_ids=()):
        self.fixed = layouts is not None
        self._graphs: dict[int, SegmentDistances] = {}  # per first row of identical layouts: one graph, one check
        self._graph_row: dict[int, int] = {}
        if not self.fixed:
            self.coord = self.chain = None
            self.any_general = False
            return
        self._layouts, self._edge_length = layouts, edge_length
        #: ``[M, N]`` chain coordinates and ``[M]`` whether each fixed layout is a chain
        self.coord, self.chain = chain_coordinates(layouts, edge_length)
        self.any_general = not bool(self.chain.all())
        first: dict[tuple, int] = {}
        for m in (~self.chain).nonzero().squeeze(-1).tolist():
            row = self._row(m)
            key = tuple(row.get(k).cpu().numpy().tobytes() for k in sorted(row.keys()))
            self._graph_row[m] = first.setdefault(key, m)
            if self._graph_row[m] == m:
                self._graphs[m] = _pose_graph(row[0])
                _check_connected(self._graphs[m], row[0], env_ids[m], m)

    def coordinates(self, layouts: TensorDictBase, bank: Tensor) -> Tensor:
        """``[n, N]`` chain coordinates of new episodes on ``layouts`` (rows ``bank [n]`` of the bank).

        Raises:
            KeysRLError: a fresh layout is no chain.
        """
        if self.fixed:
            return self.coord[bank]
        coord, chain = chain_coordinates(layouts)
        if not chain.all():
            raise KeysRLError(
                "path tracking on fresh layouts needs the generator's pose chain (pose i joined to pose i+1 and "
                "nothing else), and a generated layout breaks it. Fix: use fixed layouts (env.fresh_layouts=false)."
            )
        return coord

    def distances(self, coord: Tensor, bank: Tensor, source: Tensor) -> Tensor:
        """``[n, N]`` geodesic distances from pose node ``source [n]`` to every node (``inf``: not a pose).

        ``coord``: the rows' :meth:`coordinates`; ``bank [n]``: their rows of the bank.
        """
        d = (coord - coord.gather(1, source[:, None])).abs().nan_to_num(nan=math.inf)
        if self.any_general:
            rows = (~self.chain[bank]).nonzero().squeeze(-1)
            for m in bank[rows].unique().tolist():
                r = rows[bank[rows] == m]
                d[r] = self._graphs[self._graph_row[m]].from_sources(source[r])
        return d

    def move_length(self, coord: Tensor, bank: Tensor, src: Tensor, dst: Tensor) -> Tensor:
        """``[n]`` geodesic distance between pose nodes ``src [n]`` and ``dst [n]`` (arguments as :meth:`distances`)."""
        d = (coord.gather(1, dst[:, None]) - coord.gather(1, src[:, None])).abs().squeeze(1)
        if self.any_general:
            rows = (~self.chain[bank]).nonzero().squeeze(-1)
            for m in bank[rows].unique().tolist():
                r = rows[bank[rows] == m]
                d[r] = self._graphs[self._graph_row[m]].between(src[r], dst[r])
        return d

    def new_paths(self, layouts: TensorDictBase, bank: Tensor, found: Tensor, start_pose: int | str | None,
                  generator: torch.Generator) -> dict:
        """The path entries of new episodes' state.

        Args:
            layouts: ``[n]`` the episodes' layouts; ``bank [n]`` their rows of the bank.
            found: ``[n, N]`` bool, the poses that see a target instance.
            start_pose: the env's ``start_pose``: ``None`` (the first goal is free), a pose
                node index, or ``"random"`` (uniform over the poses: one number per row
                from ``generator``).

        Returns:
            ``pose_coord [n, N]``, ``position [n]`` (-1 without a start pose), ``optimal [n]``
            (the shortest path to a pose in ``found``; 0 without a start pose), ``moved [n, 1]``
            (0) and ``bank [n]``.
        """
        n, device = found.shape[0], found.device
        coord = self.coordinates(layouts, bank)
        if start_pose is None:
            start = torch.full((n,), -1, dtype=torch.long, device=device)
            optimal = torch.zeros(n, device=device)
        else:
            if start_pose == "random":
                start = uniform_choice(layouts[K.POSE_MASK], generator)
            else:
                start = torch.full((n,), start_pose, dtype=torch.long, device=device)
            optimal = -masked_max(-self.distances(coord, bank, start), found).squeeze(-1)  # the nearest pose seeing it
        return {"pose_coord": coord, "position": start, "optimal": optimal, "moved": torch.zeros(n, 1, device=device),
                "bank": bank}

    def _row(self, m: int) -> TensorDict:
        row = self._layouts[m:m + 1].select(*K.GEOMETRY_KEYS)
        if self._edge_length is not None:
            row.set(K.EDGE_LENGTH, self._edge_length[m:m + 1])
        return row


def _pose_graph(row: TensorDict) -> SegmentDistances:
    """The :class:`SegmentDistances` of one layout's pose–pose edges (``row``: unbatched)."""
    pose, (src, dst) = row[K.POSE_MASK], row[K.EDGE_INDEX]
    keep = row[K.EDGE_MASK] & pose[src] & pose[dst]
    weight = row[K.EDGE_LENGTH][keep] if K.EDGE_LENGTH in row.keys() else None
    if weight is not None:
        check_weights(weight, "the layout's edge_length")
    return SegmentDistances(pose, src[keep], dst[keep], weight)


def _check_connected(graph: SegmentDistances, row: TensorDict, env_id: int, m: int) -> None:
    pose = row[K.POSE_MASK]
    first = int(pose.nonzero()[0, 0])
    cut = pose & torch.isinf(graph.from_sources(torch.tensor([first], device=pose.device))[0])
    if cut.any():
        raise KeysRLError(
            f"the layout of environment id {env_id} (row {m}) has {int(cut.sum())} of its "
            f"{int(pose.sum())} poses unreachable from pose node {first} (e.g. node "
            f"{int(cut.nonzero()[0, 0])}): path lengths need a connected pose graph. Fix: add the missing "
            "pose–pose edges to the map, play on one piece (keys_rl.world.maps.pieces.path_piece(map), "
            "as python -m keys_rl.evaluate does with eval.map), or turn path tracking off (start_pose=None, "
            "travel_cost=0, track_path=False)."
        )
