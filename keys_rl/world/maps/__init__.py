r"""Real semantic maps as files: the ``keys_rl.map`` JSON format, its validation and conversions.

A semantic graph map (what an object-based SLAM system builds, or what the generator
draws) has *pose nodes*, the places the robot has been, and *landmark nodes*, the mapped
furniture. Pose–pose edges are traversable; a landmark–pose link says that the landmark
is in reach of (visible from) the pose. One file holds one map (full reference:
``docs/map_format.md``)::

    {
      "format": "keys_rl.map",
      "version": 1,
      "name": "flat 3b",                                    (optional)
      "meta": {"frame": "map", "units": "m"},               (optional, kept verbatim)
      "poses":      [{"id": "p0", "position": [0.5, 1.0], "room": "kitchen"}, ...],
      "landmarks":  [{"id": "fridge-1", "class": "fridge", "position": [0.1, 1.9]}, ...],
      "edges":      [{"source": "p0", "target": "p1", "length": 0.8}, ...],
      "visibility": [{"landmark": "fridge-1", "pose": "p0"}, ...]
    }

``position`` (2 or 3 numbers, one dimension for the whole file), ``room`` and
``length`` are optional; ``landmarks``, ``edges`` and ``visibility`` may be omitted
(empty). Ids are strings or integers, unique over poses *and* landmarks, and compared
exactly (``1`` and ``"1"`` differ). The file is read with :mod:`json` only; nothing in
it is ever executed.

**Class ids.** A map's *class table* (:attr:`SemanticMap.classes`) is the ontology's
table (:attr:`keys_rl.world.Ontology.classes`) followed by the map's *extra*
landmark classes, in order of first appearance. A landmark class matches an ontology
class when both have the same word tokens (:func:`keys_rl.world.vocab.split_name`:
``"TV"`` = ``"tv"``, ``"kitchen table"`` = ``"kitchen-table"``) and then takes the
ontology's spelling and id, so a map that uses only ontology classes has exactly the
class ids of the generator's maps. Any other class (``"lamp"``) is allowed if the
vocabulary has a word vector for it (``allow_extra_classes=False`` refuses it): a GCN
policy only ever sees word vectors, so it can read such a landmark, but the hidden spawn
models of :mod:`keys_rl.world` know nothing about it. :meth:`SemanticMap.with_classes`
appends more names (e.g. a query's target word) without changing any existing id.

**Scene graphs.** :func:`from_scene_graph` reads a Hydra / Kimera 3D scene graph through
``spark_dsg`` (an optional extra; :mod:`keys_rl.world.maps.dsg` says what is carried over).

**Edge lengths.** An edge's length is its ``length`` field, else the Euclidean distance
between the positions of its two poses. Either every pose–pose edge has a length
(a metric map) or none has (distances count hops); a mix is an error.

Example:
    >>> from keys_rl.world.maps import load_map
    >>> m = load_map("examples/apartment.json", "paper")
    >>> m.num_poses, m.num_landmarks, m.extra_classes
    (32, 20, ())
    >>> td = m.to_layout()                       # the env's layout tensors, batch [1]
    >>> td["node_class"].shape, td["edge_index"].shape
    (torch.Size([1, 52]), torch.Size([1, 2, 97]))
"""

from keys_rl.world.maps.format import FORMAT, VERSION, MapFormatError
from keys_rl.world.maps.semantic_map import SemanticMap
from keys_rl.world.maps.files import load_map, save_map
from keys_rl.world.maps.convert import from_generated, from_networkx
from keys_rl.world.maps.dsg import from_scene_graph, load_label_map

__all__ = ["FORMAT", "VERSION", "MapFormatError", "SemanticMap", "from_generated", "from_networkx", "from_scene_graph",
           "load_label_map", "load_map", "save_map"]
