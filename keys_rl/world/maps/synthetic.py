"""Synthetic SLAM-sized maps: :func:`slam_map`, a robot's metric trajectory through a house with loop closures.

For trying keys_rl at the scale of a real SLAM map without one (the benchmark
``benchmarks/large_maps.py`` and the tests use it): the map is a ``keys_rl.map`` object,
read by :func:`~keys_rl.world.load_map` like a file.
"""

from __future__ import annotations

import math
import random
from collections import defaultdict

from keys_rl.world.ontology import Ontology, as_ontology

__all__ = ["slam_map"]


def _near(cells, pos, p, radius):
    """Indices in the spatial hash ``cells`` (cell size ``radius``) within ``radius`` of ``p``."""
    cx, cy = int(p[0] // radius), int(p[1] // radius)
    out = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            out += [i for i in cells.get((cx + dx, cy + dy), ()) if math.dist(pos[i], p) <= radius]
    return out


def slam_map(num_poses: int = 5000, loop_closures: int = 51, seed: int = 0, ontology: Ontology | str = "paper") -> dict:
    """A SLAM-like ``keys_rl.map`` object: a metric trajectory through rooms, loop closures, furniture.

    The robot walks at random through a 16 m x 12 m house of 4 x 3 rooms (room types of
    the ontology in turn), one pose every 0.4 m; consecutive poses are joined by an edge
    (its length: the distance of their positions). ``loop_closures`` further edges join
    poses that revisit a place (within 0.5 m, at least 30 poses apart), drawn among all
    such pairs. One landmark per 25 poses, of a furniture class of the room it stands in,
    is seen from the poses within 1.5 m of it (the 8 nearest at most, and always the pose
    it was placed beside).

    Args:
        num_poses: poses of the trajectory.
        loop_closures: extra pose–pose edges between revisits (fewer if the walk has fewer).
        seed: seed of the map (Python's ``random``: the same map on every machine).
        ontology: the ontology whose room types and furniture classes the map uses.

    Example:
        >>> m = slam_map(200, 5, seed=1)
        >>> len(m["poses"]), len(m["edges"]) - 199
        (200, 5)
    """
    rng = random.Random(seed)
    onto = as_ontology(ontology)
    rooms = dict(zip(onto.rooms, onto.room_furniture))
    names = list(rooms)
    cols, rows_, size = 4, 3, 4.0  # a 16 m x 12 m house of 12 rooms
    room_of = {(c, r): names[(c + r * cols) % len(names)] for c in range(cols) for r in range(rows_)}
    pos, heading, p = [], rng.uniform(0, 2 * math.pi), (size / 2, size / 2)
    for _ in range(num_poses):
        pos.append(p)
        heading += rng.gauss(0.0, 0.35)
        q = (p[0] + 0.4 * math.cos(heading), p[1] + 0.4 * math.sin(heading))
        if not (0.2 < q[0] < cols * size - 0.2 and 0.2 < q[1] < rows_ * size - 0.2):
            heading += math.pi  # turn at the outer walls
            q = (p[0] + 0.4 * math.cos(heading), p[1] + 0.4 * math.sin(heading))
        p = q
    cells = defaultdict(list)
    for i, q in enumerate(pos):
        cells[int(q[0] // 0.5), int(q[1] // 0.5)].append(i)
    candidates = sorted({(min(i, j), max(i, j)) for i in range(num_poses) for j in _near(cells, pos, pos[i], 0.5)
                         if abs(i - j) >= 30 and math.dist(pos[i], pos[j]) > 0.01})  # (no zero-length edge)
    closures = rng.sample(candidates, min(loop_closures, len(candidates)))
    room = [room_of[min(int(q[0] // size), cols - 1), min(int(q[1] // size), rows_ - 1)] for q in pos]
    poses = [{"id": f"p{i}", "position": [round(q[0], 4), round(q[1], 4)], "room": room[i]} for i, q in enumerate(pos)]
    edges = [{"source": f"p{i}", "target": f"p{i + 1}"} for i in range(num_poses - 1)]
    edges += [{"source": f"p{i}", "target": f"p{j}"} for i, j in sorted(closures)]
    vis_cells = defaultdict(list)
    for i, q in enumerate(pos):
        vis_cells[int(q[0] // 1.5), int(q[1] // 1.5)].append(i)
    landmarks, visibility = [], []
    for k in range(max(num_poses // 25, 1)):
        at = rng.randrange(num_poses)
        q = (pos[at][0] + rng.uniform(-0.5, 0.5), pos[at][1] + rng.uniform(-0.5, 0.5))
        landmarks.append({"id": f"l{k}", "class": rng.choice(rooms[room[at]]), "position": [round(q[0], 4), round(q[1], 4)]})
        seen = sorted(set(_near(vis_cells, pos, q, 1.5)) | {at}, key=lambda i: math.dist(pos[i], q))[:8]
        visibility += [{"landmark": f"l{k}", "pose": f"p{i}"} for i in sorted(seen)]
    return {"format": "keys_rl.map", "version": 1, "name": f"slam-{num_poses}", "meta": {"units": "m"},
            "poses": poses, "landmarks": landmarks, "edges": edges, "visibility": visibility}
