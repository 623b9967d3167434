r"""Batched generator of semantic graph maps and of the hidden spawn model (pure torch).

A map has ``P`` pose nodes (the robot's trajectory) and up to ``L`` landmark nodes
(furniture). Node slots are ``[0, P)`` for poses and ``[P, P + L)`` for landmarks; a
map with fewer landmarks leaves slots empty (``node_mask`` False).

Generation follows the paper ("Datasets") with the decisions of DESIGN.md:

1. **Pose backbone**: poses form a chain, pose ``i`` joined to pose ``i+1``.
   Pose 0 has a uniform room type; each next pose keeps its predecessor's room
   with probability ``room_stay_prob`` (0.95), otherwise takes one of the other
   rooms uniformly.
2. **Landmarks**: their number is uniform on ``{landmarks_min..landmarks_max}``;
   each picks an anchor pose uniformly and a class uniformly from the anchor
   room's furniture list. It is also visible from the next pose with probability
   ``visibility_prob``, and from the one after that again, ... while the room
   stays the same, so the number of extra poses is geometric, truncated at the
   end of the room run and at ``max_visibility - 1`` (with the default 16 the
   truncation has probability ``0.5**15``).
3. **Hidden spawn model** ``P(target | furniture)``: for every allowed pair of
   the ontology, ``P ~ U(spawn_low, spawn_high)``; zero for every other pair.

An *environment id* fixes both the layout and ``P`` through CPU generators seeded
from the id (:func:`environment`), so environment 7 is the same house with the same
hidden model on every machine.

Example:
    >>> import torch
    >>> from keys_rl.world.ontology import Ontology
    >>> from keys_rl.world.generator import WorldConfig, generate_layouts
    >>> onto = Ontology.load("paper")
    >>> maps = generate_layouts(4, WorldConfig(), onto, torch.Generator().manual_seed(0))
    >>> maps["node_class"].shape, maps["edge_index"].shape
    (torch.Size([4, 1500]), torch.Size([4, 2, 2999]))
"""

from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass, fields

import torch
from tensordict import TensorDict

from keys_rl import keys as K
from keys_rl.errors import ConfigError, check_int
from keys_rl.world.ontology import Ontology
from keys_rl.world.sightings import add_sightings


@dataclass(frozen=True)
class WorldConfig:
    """Sizes and probabilities of the map generator (``conf/env/*.yaml: world``).

    Args:
        num_poses: pose nodes per map (paper: 1000).
        room_stay_prob: probability that a pose keeps its predecessor's room (0.95).
        landmarks_min, landmarks_max: landmark count range, inclusive (100, 500).
        visibility_prob: probability that a landmark stays visible from the next pose
            of the same room (0.5).
        max_visibility: cap on the number of poses that see one landmark.
        edges_per_landmark: edge slots reserved per landmark (mean use is about 2);
            a map that needs more is an error that says to raise it.
        spawn_low, spawn_high: range of the hidden spawn probabilities (0.1, 0.9).
        instance_stays: probability that an object of the target class already in the map (a
            landmark of that class: a *known instance*, :mod:`keys_rl.world.spawn`) still holds
            one (0.8, assumed; 0: such a sighting is no evidence). The paper's world has none.
        sightings: stale sightings added to every generated map (0, the paper's world):
            landmarks of a training target class seen where a furniture landmark that allows
            it is seen (:mod:`keys_rl.world.sightings`).
    """

    num_poses: int = 1000
    room_stay_prob: float = 0.95
    landmarks_min: int = 100
    landmarks_max: int = 500
    visibility_prob: float = 0.5
    max_visibility: int = 16
    edges_per_landmark: int = 4
    spawn_low: float = 0.1
    spawn_high: float = 0.9
    instance_stays: float = 0.8
    sightings: int = 0

    def __post_init__(self):
        f = "env.world."
        for name in ("num_poses", "landmarks_min", "landmarks_max", "max_visibility", "edges_per_landmark"):
            check_int(getattr(self, name), f + name, fix=f"set {f}{name}=<int >= 1>")
        if self.landmarks_min > self.landmarks_max:
            raise ConfigError(
                f + "landmarks_min", self.landmarks_min, f"<= {f}landmarks_max ({self.landmarks_max})",
                "swap the two values so that the range reads low..high",
            )
        check_int(self.sightings, f + "sightings", minimum=0, fix=f"set {f}sightings=<int >= 0>")
        for name in ("room_stay_prob", "visibility_prob", "spawn_low", "spawn_high", "instance_stays"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0.0 <= v <= 1.0 or math.isnan(v):
                raise ConfigError(f + name, v, "a probability in [0, 1]", f"set {f}{name}=<value in [0, 1]>")
        if self.spawn_low > self.spawn_high:
            raise ConfigError(f + "spawn_low", self.spawn_low, f"<= {f}spawn_high ({self.spawn_high})", "swap the two values")

    @classmethod
    def from_config(cls, cfg) -> WorldConfig:
        """Builds from a mapping / OmegaConf node; unknown fields are an error."""
        if cfg is None:
            return cls()
        if isinstance(cfg, cls):
            return cfg
        cfg = dict(cfg)
        names = {f.name for f in fields(cls)}
        extra = sorted(set(cfg) - names)
        if extra:
            hint = {e: difflib.get_close_matches(e, names, n=1) for e in extra}
            raise ConfigError(f"env.world.{extra[0]}", cfg[extra[0]], f"one of the fields {sorted(names)}", f"did you mean {hint}?")
        return cls(**cfg)

    @property
    def num_nodes(self) -> int:
        return self.num_poses + self.landmarks_max + self.sightings

    @property
    def num_edges(self) -> int:
        return self.num_poses - 1 + (self.landmarks_max + self.sightings) * min(self.edges_per_landmark,
                                                                               self.max_visibility)

    def to_dict(self) -> dict:
        return asdict(self)


def _run_ends(room: torch.Tensor) -> torch.Tensor:
    """``[n, P]``: index of the last pose of the room run that contains each pose."""
    n, p = room.shape
    idx = torch.arange(p, device=room.device).expand(n, p)
    last = torch.ones_like(room, dtype=torch.bool)
    last[:, :-1] = room[:, 1:] != room[:, :-1]
    ends = torch.where(last, idx, torch.full_like(idx, p))
    return ends.flip(-1).cummin(-1).values.flip(-1)


def generate_layouts(
    n: int, cfg: WorldConfig, ontology: Ontology, generator: torch.Generator, room_table=None
) -> TensorDict:
    """Samples ``n`` map layouts (graph + furniture) on the generator's device.

    Args:
        n: number of maps.
        cfg: sizes and probabilities.
        ontology: rooms and their furniture.
        generator: the only source of randomness.
        room_table: optional ``(table [R, F], counts [R])`` of class ids per room type,
            instead of the ontology's (the proxy task places other classes).

    Returns:
        A TensorDict of batch size ``[n]`` with ``node_class [n, N]``, ``node_mask``,
        ``pose_mask`` ``[n, N]``, ``edge_index [n, 2, E]``, ``edge_mask [n, E]`` and
        ``room [n, P]``, where ``N = P + L`` and ``E = cfg.num_edges``.
        Edges ``[0, P-1)`` are the pose chain ``(i, i+1)``; then come the
        ``(landmark, pose)`` visibility edges, packed, grouped by landmark.
    """
    dev = generator.device
    table, counts = (t.to(dev) for t in (room_table or ontology.room_table))
    P, L, V, R = cfg.num_poses, cfg.landmarks_max, cfg.max_visibility, len(counts)
    rand = lambda *s: torch.rand(*s, generator=generator, device=dev)  # noqa: E731
    randint = lambda lo, hi, *s: torch.randint(lo, hi, s, generator=generator, device=dev)  # noqa: E731

    # 1. rooms along the trajectory: a change adds an offset in {1..R-1} (mod R)
    room0 = randint(0, R, n, 1)
    change = rand(n, P - 1) >= cfg.room_stay_prob
    offset = randint(1, R, n, P - 1) if R > 1 else torch.zeros(n, P - 1, dtype=torch.long, device=dev)
    steps = torch.cat([room0, change * offset], dim=1)
    room = steps.cumsum(1) % R

    # 2. landmarks: count, anchor pose, class from the anchor room, visibility run
    count = randint(cfg.landmarks_min, cfg.landmarks_max + 1, n)
    valid = torch.arange(L, device=dev) < count[:, None]
    anchor = randint(0, P, n, L)
    lm_room = room.gather(1, anchor)
    pick = (rand(n, L) * counts[lm_room]).long().clamp_max(counts[lm_room] - 1)
    lm_class = table[lm_room, pick]
    p = cfg.visibility_prob
    if p <= 0.0:
        extra = torch.zeros(n, L, dtype=torch.long, device=dev)
    elif p >= 1.0:
        extra = torch.full((n, L), V, dtype=torch.long, device=dev)
    else:  # geometric number of successes: P(extra >= k) = p**k
        extra = (torch.log1p(-rand(n, L)) / math.log(p)).floor().long()
    extra = torch.minimum(extra, _run_ends(room).gather(1, anchor) - anchor).clamp_max(V - 1)

    v = torch.arange(V, device=dev)
    seen_pose = anchor[..., None] + v  # [n, L, V]
    lm_edge_mask = valid[..., None] & (v <= extra[..., None])
    # pack the (landmark, pose) edges into cfg.num_edges - (P - 1) slots
    lm_edge_mask = lm_edge_mask.reshape(n, -1)
    cap = L * min(cfg.edges_per_landmark, V)  # (cfg.num_edges - (P - 1), less the sightings' slots)
    used = lm_edge_mask.sum(1)
    if int(used.max()) > cap:
        raise ConfigError(
            "env.world.edges_per_landmark", cfg.edges_per_landmark,
            f"room for {int(used.max())} visibility edges in one map (have {cap})",
            f"set env.world.edges_per_landmark={-(-int(used.max()) // L) + 1}",
        )
    slot = torch.where(lm_edge_mask, lm_edge_mask.cumsum(1) - 1, cap)  # invalid -> dump slot
    lm_edges = torch.zeros(n, 2, cap + 1, dtype=torch.long, device=dev)
    pairs = torch.stack([(P + torch.arange(L, device=dev))[:, None].expand(L, V).reshape(-1).expand(n, -1), seen_pose.reshape(n, -1)], 1)
    lm_edges.scatter_(2, slot[:, None].expand(n, 2, -1), pairs)
    lm_edges[:, :, cap] = 0
    chain = torch.arange(P - 1, device=dev)
    edge_index = torch.cat([torch.stack([chain, chain + 1]).expand(n, 2, P - 1), lm_edges[:, :, :cap]], dim=2)
    edge_mask = torch.cat(
        [torch.ones(n, P - 1, dtype=torch.bool, device=dev), torch.arange(cap, device=dev) < used[:, None]], 1
    )
    edge_index = torch.where(edge_mask[:, None], edge_index, 0)

    node_class = torch.cat([torch.zeros(n, P, dtype=torch.long, device=dev), torch.where(valid, lm_class, 0)], 1)
    node_mask = torch.cat([torch.ones(n, P, dtype=torch.bool, device=dev), valid], 1)
    pose_mask = torch.zeros_like(node_mask)
    pose_mask[:, :P] = True
    layouts = TensorDict(
        {
            K.NODE_CLASS: node_class,
            K.NODE_MASK: node_mask,
            K.POSE_MASK: pose_mask,
            K.EDGE_INDEX: edge_index,
            K.EDGE_MASK: edge_mask,
            K.ROOM: room,
        },
        batch_size=[n],
        device=dev,
    )
    return add_sightings(layouts, cfg.sightings, min(cfg.edges_per_landmark, V), ontology, generator)


def sample_spawn_model(cfg: WorldConfig, ontology: Ontology, generator: torch.Generator) -> torch.Tensor:
    """Draws a hidden spawn model: ``[C, C]`` with ``P[t, f] ~ U(low, high)`` on allowed pairs, else 0."""
    allowed = ontology.allowed.to(generator.device)
    u = torch.rand(allowed.shape, generator=generator, device=generator.device)
    return torch.where(allowed, cfg.spawn_low + (cfg.spawn_high - cfg.spawn_low) * u, 0.0)


def _id_generator(env_id: int, stream: int) -> torch.Generator:
    check_int(env_id, "env.id", minimum=0, expected="a non-negative integer environment id",
              fix="e.g. env.id=0 (the paper uses ids 0..19)")
    return torch.Generator().manual_seed((env_id * 1_000_003 + stream * 7_919 + 12_345) % (2**63 - 1))


def environment(env_ids, cfg: WorldConfig, ontology: Ontology) -> tuple[TensorDict, torch.Tensor]:
    """The fixed layouts and spawn models of environment ids (CPU, machine independent).

    Args:
        env_ids: an int or a sequence of ints.

    Returns:
        ``(layouts [M], spawn_models [M, C, C])`` for the ``M`` ids, in order.
    """
    env_ids = [env_ids] if isinstance(env_ids, int) else list(env_ids)
    if not env_ids:
        raise ConfigError("env ids", env_ids, "at least one environment id")
    layouts = torch.cat([generate_layouts(1, cfg, ontology, _id_generator(i, 0)) for i in env_ids])
    models = torch.stack([sample_spawn_model(cfg, ontology, _id_generator(i, 1)) for i in env_ids])
    return layouts, models
