"""A semantic graph map in memory, :class:`SemanticMap`: ids, classes, edges, and its layout tensors.

The file format it reads from and writes to is described in :mod:`keys_rl.world.maps`.
"""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Sequence
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict

from keys_rl import keys as K
from keys_rl.errors import KeysRLError, shorten
from keys_rl.world.generator import WorldConfig
from keys_rl.world.maps.format import FORMAT, VERSION, class_key
from keys_rl.world.ontology import POSE_TOKEN
from keys_rl.world.vocab import split_name

__all__ = ["SemanticMap"]


def import_networkx():
    """The ``networkx`` module, or an ``ImportError`` that says how to install it."""
    try:
        import networkx  # optional extra: pip install 'keys_rl[graph]'
    except ImportError as err:
        raise ImportError(
            f"networkx conversion needs the networkx package ({err}). Install it with "
            "`pip install 'keys_rl[graph]'` (or `pip install networkx`)."
        ) from err
    return networkx


@dataclass(frozen=True, eq=False)
class SemanticMap:
    """One semantic graph map: pose nodes, landmark nodes, traversable edges, visibility links.

    Build it with :func:`~keys_rl.world.load_map`, :func:`~keys_rl.world.from_networkx` or
    :func:`~keys_rl.world.from_generated`; they validate the input. Nodes are indexed poses
    first, then landmarks — the node order of :meth:`to_layout` (pose ``i`` is node ``i``,
    landmark ``j`` is node ``P + j``).

    Attributes:
        pose_ids (tuple): original ids of the ``P`` poses, in file order.
        landmark_ids (tuple): original ids of the ``L`` landmarks.
        landmark_classes (tuple[str]): class name of each landmark (the ontology's
            spelling where it matches an ontology class).
        classes (tuple[str]): the class table, ``ontology.classes`` + :attr:`extra_classes`.
        num_ontology_classes (int): length of the ontology's part of :attr:`classes`.
        edges (Tensor): ``[2, E_p]`` int64 pose indices of the traversable edges.
        visibility (Tensor): ``[2, E_v]`` int64 ``(landmark index, pose index)`` pairs.
        edge_lengths (Tensor | None): ``[E_p]`` float64 lengths; ``None`` on a hop map.
        pose_positions (Tensor | None): ``[P, D]`` float64 (``D`` = 2 or 3), NaN rows where
            a pose has no position; ``None`` when no node has one.
        landmark_positions (Tensor | None): ``[L, D]`` float64, likewise.
        pose_rooms (tuple[str | None]): room of each pose, ``None`` where not given.
        name (str | None): the map's name.
        meta (dict): the file's free-form ``meta`` object.
        source (str): where the map was read from.
    """

    pose_ids: tuple
    landmark_ids: tuple
    landmark_classes: tuple
    classes: tuple
    num_ontology_classes: int
    edges: torch.Tensor
    visibility: torch.Tensor
    edge_lengths: torch.Tensor | None = None
    pose_positions: torch.Tensor | None = None
    landmark_positions: torch.Tensor | None = None
    pose_rooms: tuple = ()
    name: str | None = None
    meta: dict = field(default_factory=dict)
    source: str = "<dict>"

    def __repr__(self) -> str:
        metric = "hops" if self.edge_lengths is None else "lengths"
        name = shorten(repr(self.name), 80)  # (a name may be as long as the file)
        return (f"SemanticMap(name={name}, poses={self.num_poses}, landmarks={self.num_landmarks}, "
                f"edges={self.edges.shape[1]} ({metric}), visibility={self.visibility.shape[1]}, "
                f"extra_classes={list(self.extra_classes)})")

    # -------------------------------------------------------------- sizes, ids
    @property
    def num_poses(self) -> int:
        return len(self.pose_ids)

    @property
    def num_landmarks(self) -> int:
        return len(self.landmark_ids)

    @property
    def num_nodes(self) -> int:
        return self.num_poses + self.num_landmarks

    @property
    def node_ids(self) -> tuple:
        """Ids of all nodes in layout order (poses, then landmarks)."""
        return (*self.pose_ids, *self.landmark_ids)

    @property
    def extra_classes(self) -> tuple:
        """The class names of this map that the ontology does not have."""
        return self.classes[self.num_ontology_classes:]

    @property
    def rooms(self) -> tuple:
        """The distinct rooms of the poses, in order of first appearance."""
        return tuple(dict.fromkeys(r for r in self.pose_rooms if r is not None))

    @property
    def landmark_class_ids(self) -> torch.Tensor:
        """``[L]`` int64: each landmark's row in :attr:`classes`."""
        index = {c: i for i, c in enumerate(self.classes)}
        return torch.tensor([index[c] for c in self.landmark_classes], dtype=torch.long)

    def pose_index(self, pose_id) -> int:
        """The index (= node index) of the pose with id ``pose_id``."""
        return self._node_index(pose_id, self.pose_ids, "pose")

    def landmark_index(self, landmark_id) -> int:
        """The index of the landmark with id ``landmark_id`` (its node index is ``P + index``)."""
        return self._node_index(landmark_id, self.landmark_ids, "landmark")

    @staticmethod
    def _node_index(node_id, ids: tuple, kind: str) -> int:
        for i, x in enumerate(ids):
            if x == node_id and type(x) is type(node_id):
                return i
        close = difflib.get_close_matches(str(node_id), [str(x) for x in ids], n=3)
        raise KeysRLError(f"this map has no {kind} with id {node_id!r}; closest {kind} ids: {close or list(ids[:3])}.")

    # ------------------------------------------------------------------ classes
    def class_id(self, name: str) -> int:
        """The row of ``name`` in :attr:`classes` (names match by word tokens: ``"TV"`` = ``"tv"``).

        Raises:
            KeysRLError: the name is not in the table; :meth:`with_classes` adds it.
        """
        key = class_key(name)
        for i, c in enumerate(self.classes):
            if i and class_key(c) == key:
                return i
        raise KeysRLError(
            f"class {name!r} is not in this map's class table (the ontology's classes and the map's extra "
            f"landmark classes {list(self.extra_classes)}). Add it with SemanticMap.with_classes([{name!r}])."
        )

    def with_classes(self, names: Sequence[str]) -> SemanticMap:
        """A copy whose class table ends with those of ``names`` it does not have yet.

        Existing class ids never change, so layouts of the copy equal the original's. This
        is how a query adds a target word that is neither an ontology class nor in the map.

        Example:
            >>> from keys_rl.world import load_map
            >>> m = load_map("examples/apartment.json", "paper")
            >>> m2 = m.with_classes(["scissors", "fridge"])   # fridge is already there
            >>> m2.classes[-1], len(m2.classes) - len(m.classes)
            ('scissors', 1)
        """
        if isinstance(names, str):
            names = [names]
        table, keys = list(self.classes), {class_key(c) for c in self.classes[1:]}
        for name in names:
            if not isinstance(name, str) or not split_name(name) or name.strip() == POSE_TOKEN:
                raise KeysRLError(f"class name {name!r} is invalid: expected a non-empty word or phrase.")
            if class_key(name) not in keys:
                keys.add(class_key(name))
                table.append(" ".join(name.split()))
        return dataclasses.replace(self, classes=tuple(table))

    # ------------------------------------------------------------------ layouts
    def to_layout(self, world_capacity: WorldConfig | tuple[int, int] | None = None) -> TensorDict:
        """The map as the env's layout tensors (:func:`keys_rl.world.generate_layouts` format).

        Node slots: poses ``[0, P)``, landmarks ``[P, P + L)``, then padding. Edge slots:
        the ``E_p`` pose–pose edges (file order, as given), then the ``E_v``
        ``(landmark node, pose node)`` visibility edges (file order), then padding
        (``edge_index`` 0, ``edge_mask`` False).

        Args:
            world_capacity: pad to an env's sizes: a :class:`~keys_rl.world.WorldConfig`
                (``N = num_nodes``, ``E = num_edges``) or ``(N, E)``; ``None``: no padding,
                ``N = P + L`` and ``E = E_p + E_v``, at least 1 (a map without edges or landmarks
                gets one masked slot, so that its edge dimension is never empty).

        Returns:
            A TensorDict of batch size ``[1]`` with ``node_class``, ``node_mask``,
            ``pose_mask`` ``[1, N]``, ``edge_index [1, 2, E]``, ``edge_mask [1, E]`` and
            ``edge_length [1, E]`` (float32: pose–pose edge lengths, 1.0 each on a hop map,
            0 elsewhere). ``node_class`` holds rows of :attr:`classes`.

        Raises:
            KeysRLError: the map does not fit ``world_capacity``.
        """
        P, L = self.num_poses, self.num_landmarks
        Ep, Ev = self.edges.shape[1], self.visibility.shape[1]
        if world_capacity is None:
            N, E = P + L, max(Ep + Ev, 1)
        elif isinstance(world_capacity, WorldConfig):
            N, E = world_capacity.num_nodes, world_capacity.num_edges
        else:
            N, E = (int(x) for x in world_capacity)
        if P + L > N or Ep + Ev > E:
            raise KeysRLError(
                f"map {self.name or self.source!r} has {P} poses + {L} landmarks = {P + L} nodes and "
                f"{Ep} + {Ev} = {Ep + Ev} edges, but the capacity is {N} nodes and {E} edges. Use a larger "
                "world (env.world.num_poses / landmarks_max / edges_per_landmark) or to_layout() without capacity."
            )
        node_class = torch.zeros(N, dtype=torch.long)
        node_class[P:P + L] = self.landmark_class_ids
        node_mask = torch.arange(N) < P + L
        pose_mask = torch.arange(N) < P
        edge_index = torch.zeros(2, E, dtype=torch.long)
        edge_index[:, :Ep] = self.edges
        edge_index[0, Ep:Ep + Ev] = self.visibility[0] + P
        edge_index[1, Ep:Ep + Ev] = self.visibility[1]
        edge_mask = torch.arange(E) < Ep + Ev
        edge_length = torch.zeros(E, dtype=torch.float32)
        edge_length[:Ep] = 1.0 if self.edge_lengths is None else self.edge_lengths.float()
        return TensorDict(
            {
                K.NODE_CLASS: node_class,
                K.NODE_MASK: node_mask,
                K.POSE_MASK: pose_mask,
                K.EDGE_INDEX: edge_index,
                K.EDGE_MASK: edge_mask,
                K.EDGE_LENGTH: edge_length,
            },
            batch_size=[],
        ).unsqueeze(0)

    # ------------------------------------------------------------ conversions
    def to_dict(self) -> dict:
        """The map as a ``keys_rl.map`` object (JSON-ready: ids, names, floats, lists)."""

        def pos(table, i):
            if table is None or torch.isnan(table[i]).any():
                return {}
            return {"position": table[i].tolist()}

        out = {"format": FORMAT, "version": VERSION}
        if self.name is not None:
            out["name"] = self.name
        if self.meta:
            out["meta"] = self.meta
        out["poses"] = [
            {"id": pid, **pos(self.pose_positions, i), **({"room": r} if (r := self.pose_rooms[i]) is not None else {})}
            for i, pid in enumerate(self.pose_ids)
        ]
        out["landmarks"] = [
            {"id": lid, "class": self.landmark_classes[j], **pos(self.landmark_positions, j)}
            for j, lid in enumerate(self.landmark_ids)
        ]
        lengths = None if self.edge_lengths is None else self.edge_lengths.tolist()
        out["edges"] = [
            {"source": self.pose_ids[a], "target": self.pose_ids[b], **({"length": lengths[k]} if lengths else {})}
            for k, (a, b) in enumerate(self.edges.t().tolist())
        ]
        out["visibility"] = [
            {"landmark": self.landmark_ids[j], "pose": self.pose_ids[i]} for j, i in self.visibility.t().tolist()
        ]
        return out

    def to_networkx(self):
        """The map as an undirected :class:`networkx.Graph`.

        Nodes keep their ids and carry ``kind`` (``"pose"`` / ``"landmark"``), ``room``,
        ``class`` and ``position`` (a tuple) where present; pose–pose edges carry
        ``kind="traversable"`` and ``length`` (metric maps), visibility edges
        ``kind="visibility"``. ``G.graph`` holds ``name`` and ``meta``.
        :func:`~keys_rl.world.from_networkx` reads the same attributes back.
        """
        nx = import_networkx()
        G = nx.Graph(name=self.name or "", meta=dict(self.meta))
        for i, pid in enumerate(self.pose_ids):
            attrs = {"kind": "pose"}
            if self.pose_rooms[i] is not None:
                attrs["room"] = self.pose_rooms[i]
            if self.pose_positions is not None and not torch.isnan(self.pose_positions[i]).any():
                attrs["position"] = tuple(self.pose_positions[i].tolist())
            G.add_node(pid, **attrs)
        for j, lid in enumerate(self.landmark_ids):
            attrs = {"kind": "landmark", "class": self.landmark_classes[j]}
            if self.landmark_positions is not None and not torch.isnan(self.landmark_positions[j]).any():
                attrs["position"] = tuple(self.landmark_positions[j].tolist())
            G.add_node(lid, **attrs)
        lengths = None if self.edge_lengths is None else self.edge_lengths.tolist()
        for k, (a, b) in enumerate(self.edges.t().tolist()):
            G.add_edge(self.pose_ids[a], self.pose_ids[b], kind="traversable",
                       **({"length": lengths[k]} if lengths else {}))
        for j, i in self.visibility.t().tolist():
            G.add_edge(self.landmark_ids[j], self.pose_ids[i], kind="visibility")
        return G

