"""Maps in pieces: the connected pieces of a map's pose graph, and the piece that path metrics play on.

A real places graph often falls apart (Hydra's uHumans2 apartment: 181 + 4 places). Queries
and evaluation without path metrics use the whole map; a path length between two pieces is
infinite, so every episode that measures paths (``eval.path=true``, ``+experiment=travel``:
a start pose, travel costs, the history's distance column) plays on **one** piece:
:func:`path_piece` keeps the **largest** of the pieces whose poses see some landmark (the
most poses; a tie goes to the piece that holds the earliest pose of the file; the largest
of all where no piece sees one), with its edges, the landmarks its poses see and their
visibility links. The robot starts there and the targets spawn there, since no other pose
can be reached from it.

Example:
    >>> from keys_rl.world import Ontology
    >>> from keys_rl.world.maps.parse import parse_map
    >>> m = parse_map({"format": "keys_rl.map", "version": 1, "poses": [{"id": i} for i in "abcde"],
    ...                "landmarks": [{"id": "f", "class": "fridge"}, {"id": "s", "class": "sofa"}],
    ...                "edges": [{"source": "a", "target": "b"}, {"source": "c", "target": "d"},
    ...                          {"source": "d", "target": "e"}],
    ...                "visibility": [{"landmark": "f", "pose": "a"}, {"landmark": "s", "pose": "e"}]},
    ...               Ontology.load("paper"), False, allow_extra_classes=True, source="two pieces")
    >>> pose_pieces(m)
    [[2, 3, 4], [0, 1]]
    >>> one = path_piece(m)
    >>> one.pose_ids, one.landmark_classes, one.meta["piece"]["sizes"]
    (('c', 'd', 'e'), ('sofa',), [3, 2])
    >>> import dataclasses
    >>> path_piece(dataclasses.replace(m, visibility=m.visibility[:, :1])).pose_ids  # only 'a' sees a landmark
    ('a', 'b')
"""

from __future__ import annotations

import dataclasses

from keys_rl.world.maps.semantic_map import SemanticMap

__all__ = ["path_piece", "piece_note", "pose_pieces"]


def pose_pieces(m: SemanticMap) -> list[list[int]]:
    """The pose indices of each connected piece of ``m``'s pose graph, the largest first (ties: file order)."""
    root = list(range(m.num_poses))

    def find(i: int) -> int:
        while root[i] != i:
            root[i] = root[root[i]]
            i = root[i]
        return i

    for a, b in m.edges.t().tolist():
        root[find(a)] = find(b)
    pieces: dict[int, list[int]] = {}
    for i in range(m.num_poses):
        pieces.setdefault(find(i), []).append(i)
    return sorted(pieces.values(), key=lambda p: (-len(p), p[0]))


def path_piece(m: SemanticMap) -> SemanticMap:
    """``m`` itself on one piece; else the piece that paths play on as a map (module docstring), with ``meta["piece"]``
    = ``{"poses", "of_poses", "pieces", "sizes", "landmarks", "of_landmarks"}``."""
    pieces = pose_pieces(m)
    if len(pieces) <= 1:
        return m
    lm, pose = m.visibility
    seeing = set(pose.tolist())
    keep = sorted(next((p for p in pieces if seeing.intersection(p)), pieces[0]))
    new_pose = {p: k for k, p in enumerate(keep)}
    vis_keep = [e for e, p in enumerate(pose.tolist()) if p in new_pose]
    landmarks = sorted({int(lm[e]) for e in vis_keep})
    new_lm = {j: k for k, j in enumerate(landmarks)}
    edge_keep = [e for e, a in enumerate(m.edges[0].tolist()) if a in new_pose]
    remap = lambda t, table: t.apply_(table.__getitem__)  # noqa: E731 (CPU int64 tensors, copied first)
    edges = remap(m.edges[:, edge_keep].clone(), new_pose)
    visibility = m.visibility[:, vis_keep].clone()
    visibility[0], visibility[1] = remap(visibility[0].clone(), new_lm), remap(visibility[1].clone(), new_pose)
    info = {"poses": len(keep), "of_poses": m.num_poses, "pieces": len(pieces), "sizes": [len(p) for p in pieces],
            "landmarks": len(landmarks), "of_landmarks": m.num_landmarks}
    pick = lambda t, idx: None if t is None else t[idx]  # noqa: E731
    return dataclasses.replace(
        m, pose_ids=tuple(m.pose_ids[i] for i in keep), landmark_ids=tuple(m.landmark_ids[j] for j in landmarks),
        landmark_classes=tuple(m.landmark_classes[j] for j in landmarks), edges=edges, visibility=visibility,
        edge_lengths=pick(m.edge_lengths, edge_keep), pose_positions=pick(m.pose_positions, keep),
        landmark_positions=pick(m.landmark_positions, landmarks),
        pose_rooms=tuple(m.pose_rooms[i] for i in keep) if m.pose_rooms else (), meta={**m.meta, "piece": info})


def piece_note(m: SemanticMap) -> str | None:
    """The note printed when path metrics play on one piece of a map (``m``: :func:`path_piece`'s result)."""
    info = m.meta.get("piece") if isinstance(m.meta, dict) else None
    if not info:
        return None
    return (f"note: the pose graph of map {m.source!r} has {info['pieces']} pieces ({info['sizes']} poses); path "
            f"lengths need one, so the episodes start and their targets spawn in the largest that sees a landmark: "
            f"{info['poses']} of "
            f"{info['of_poses']} poses, {info['landmarks']} of {info['of_landmarks']} landmarks "
            "(an evaluation that measures no paths plays the whole map).")
