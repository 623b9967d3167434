"""``SemanticMapEnv``: object search on semantic graph maps as a batched TorchRL env.

Each of the ``B`` rows of the batch is one episode: a map (pose nodes + furniture
landmarks), target objects spawned near furniture by the environment's hidden model
``P``, and a target class that has at least one instance in the map. The agent picks a
pose node per step (``action`` = node index); the episode ends successfully when the
chosen pose sees an instance of the target (reward 1, ``terminated``) or
unsuccessfully after ``budget`` goals (``truncated``).

Layouts. An *environment id* fixes a layout and ``P`` (:func:`keys_rl.world.environment`).
By default every episode of a row re-spawns the targets on the fixed layout of its id
(the paper's protocol); with ``fresh_layouts=True`` every episode gets a newly drawn
layout (``P`` stays that of the id). With several ids, row ``b`` plays its ``k``-th
episode on id ``ids[(b + k * B) % len(ids)]``, so ``B = 10 * len(ids)`` episodes visit
every id 10 times.

State. The env keeps the episode state (maps, spawned objects, visited poses) itself,
like a wrapped simulator; observations are the dense tensors listed in
:mod:`keys_rl.keys`. Map tensors are replaced, never written in place, so the
observations of earlier steps in a rollout stay valid without copies.

Paths (optional; the defaults leave the env exactly as without them). The robot moves
along pose–pose edges, and a move from pose ``u`` to the next goal ``v`` travels the
geodesic distance :math:`d(u, v)` of :mod:`keys_rl.envs.graph` (edge lengths of a layout's
``edge_length``, else hops). ``start_pose`` puts the robot somewhere at every reset: a
pose node index, or ``"random"`` (uniform over the poses, drawn from a generator of its
own, so maps, targets and spawns stay those of the same seed without a start pose). With
``start_pose=None`` the path starts at the first goal: the first move is free and travel
counts from goal 1 to goal 2 onwards. ``travel_cost`` subtracts
``travel_cost * d(u, v)`` from every step's reward (the paper's future work, "reward the
shortest path length"). ``track_path=True`` adds the observations ``current_pose [B]``
and ``distance [B, 1]`` (the length of the last move), and
:attr:`SemanticMapEnv.optimal_path_length` gives each episode's shortest path from its
start to the nearest pose that sees a target instance (the ``l`` of SPL).

Distances are looked up, never searched per step. The generator's maps (and every
layout whose pose–pose edges are exactly the chain ``(i, i+1)`` over pose slots
``[0, P)``) use the coordinate along the chain, :math:`d(i, j) = |x_i - x_j|`, with
:math:`x` the cumulative edge length: an ``[N]`` row per map, no matrix (an episode wave
of ``B = 1000`` on the paper env, reset + 10 steps, goes from 0.56-0.58 s to 0.60 s
with tracking, one CPU thread). Any other fixed layout gets its ``[P, P]`` all-pairs
table (Floyd–Warshall in torch, float32: 4 MB and about 0.6 s for 1000 poses, computed
once, the first time an episode uses that layout). Fresh layouts must be chains (the
generator's always are).

Example:
    >>> from keys_rl import SemanticMapEnv
    >>> env = SemanticMapEnv(batch_size=4, env_id=3, seed=0)
    >>> td = env.rollout(10, break_when_any_done=False)
    >>> td["next", "reward"].shape
    torch.Size([4, 10, 1])
    >>> env = SemanticMapEnv(batch_size=4, env_id=3, seed=0, start_pose="random", track_path=True)
    >>> td = env.rollout(10, break_when_any_done=False)
    >>> td["next", "distance"].shape, bool((td["next", "distance"] >= 0).all())
    (torch.Size([4, 10, 1]), True)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from keys_rl import keys as K
from keys_rl.baselines import uniform_choice
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.masks import host_reads_are_cheap, masked_max, rows_any
from keys_rl.world import Ontology, WorldConfig, environment, generate_layouts

_LAYOUT_KEYS = (K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK)
#: observation entries the env never changes within an episode (the map and the target)
EPISODE_STATIC_KEYS = (*_LAYOUT_KEYS, K.TARGET, K.ROOM, K.EDGE_LENGTH)
# state entries no step changes (the layout, the episode's draw): a partial step leaves them as they are
_EPISODE_STATIC_STATE = frozenset((*EPISODE_STATIC_KEYS, "found", "lm_src", "lm_dst", "lm_edge_mask", "edge_prob",
                                   "edge_log_miss", "paper_score", "pose_coord", "optimal"))
# partial steps: only in batches of at least this many rows, with at most this share of them playing (below a few
# hundred rows the bookkeeping costs more than stepping every row: training batches of 64 step fully)
_PARTIAL_STEP_MIN_ROWS, _PARTIAL_STEP_MAX_SHARE = 256, 0.5
_START_SEED_MIX = 0x9E3779B97F4A7C15  # seed of the start-pose generator: a mix of the env seed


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


def _all_pairs(num: int, src: torch.Tensor, dst: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``[num, num]`` float32 geodesic distances of an undirected graph (Floyd–Warshall, ``inf`` = unreachable)."""
    dist = torch.full((num * num,), math.inf, dtype=torch.float32, device=src.device)
    w = weight.to(torch.float32)
    dist.scatter_reduce_(0, src * num + dst, w, "amin")
    dist.scatter_reduce_(0, dst * num + src, w, "amin")
    dist = dist.view(num, num)
    dist.fill_diagonal_(0.0)
    for k in range(num):
        torch.minimum(dist, dist[:, k:k + 1] + dist[k:k + 1], out=dist)
    return dist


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


class SemanticMapEnv(EnvBase):
    """Find a target object on a semantic graph map within a budget of goals.

    Args:
        batch_size: number of parallel episodes ``B`` (default 1).
        env_id: environment id, or a sequence of ids (rows cycle through them).
        targets: ``"seen"`` (the ontology's training targets) or ``"unseen"``.
        fresh_layouts: draw a new layout every episode instead of the id's fixed one.
        budget: goals per episode (paper: 10).
        mask_visited: mask already visited poses in ``action_mask``.
        privileged: also write ``oracle_prob`` / ``oracle_paper`` (for the oracles): True
            for both, or a sequence of the ones wanted (each costs compute every step).
        world: a :class:`~keys_rl.world.WorldConfig` or mapping of its fields.
        ontology: an :class:`~keys_rl.world.Ontology`, or a name/path for
            :meth:`Ontology.load` (default ``"paper"``).
        seed: seed of the env's generator (target spawns, target choice, fresh layouts).
        device: torch device of every tensor.
        validate_actions: raise on an action outside ``action_mask``.
        layouts: optional ``[M]`` TensorDict of fixed maps in the layout format of
            :func:`keys_rl.world.generate_layouts` (e.g. ``SemanticMap.to_layout()`` of a
            map file), used instead of the ids' generated layouts; the hidden spawn
            models still come from ``env_id`` (``M`` is 1 or ``len(env_id)``). Their
            ``edge_length`` entry, if any, gives the travel distances.
        start_pose: where the robot is at every reset: ``None`` (default: nowhere, the
            path starts at the first goal), a pose node index, or ``"random"`` (uniform
            over the poses, from a generator of its own seeded by ``seed``).
        travel_cost: reward term per step, ``-travel_cost * d(current pose, goal)``
            (default 0: rewards are exactly the success indicator).
        track_path: add the observations ``current_pose`` and ``distance`` (length of
            the last move) and enable :attr:`optimal_path_length`.

    ``SemanticMapEnv()`` is the paper's environment 0 with batch size 1.

    Shapes (``track_path=True``):
        - ``current_pose``: ``[B]`` int64 node index (-1 before the first goal when
          ``start_pose`` is None)
        - ``distance``: ``[B, 1]`` float32 geodesic length of the last move (0 after a reset)
    """

    batch_locked = True

    def __init__(
        self,
        batch_size: int = 1,
        env_id: int | Sequence[int] = 0,
        targets: str = "seen",
        *,
        fresh_layouts: bool = False,
        budget: int = 10,
        mask_visited: bool = True,
        privileged: bool | Sequence[str] = False,
        world: WorldConfig | dict | None = None,
        ontology: Ontology | str | None = None,
        seed: int = 0,
        device: torch.device | str = "cpu",
        validate_actions: bool = True,
        layouts: TensorDictBase | None = None,
        start_pose: int | str | None = None,
        travel_cost: float = 0.0,
        track_path: bool = False,
    ):
        if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
            raise ConfigError("env.batch_size", batch_size, "a positive integer", "e.g. env.batch_size=64")
        if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
            raise ConfigError("env.budget", budget, "a positive integer number of goals", "the paper uses env.budget=10")
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.ontology = ontology if isinstance(ontology, Ontology) else Ontology.load(ontology or "paper")
        self.world = WorldConfig.from_config(world)
        self.env_ids = [env_id] if isinstance(env_id, int) and not isinstance(env_id, bool) else list(env_id)
        self.target_set = targets
        self.fresh_layouts, self.budget = bool(fresh_layouts), budget
        self.mask_visited, self.validate_actions = mask_visited, validate_actions
        if isinstance(privileged, bool):
            self.privileged_keys = tuple(K.PRIVILEGED_KEYS) if privileged else ()
        else:
            self.privileged_keys = tuple(privileged)
            unknown = [k for k in self.privileged_keys if k not in K.PRIVILEGED_KEYS]
            if unknown:
                raise ConfigError("privileged", list(privileged), f"True, False or a subset of {list(K.PRIVILEGED_KEYS)}")
        self.privileged = bool(self.privileged_keys)
        generated, models = environment(self.env_ids, self.world, self.ontology)
        layouts = generated if layouts is None else self._check_layouts(layouts)
        edge_length = layouts.get(K.EDGE_LENGTH) if K.EDGE_LENGTH in layouts.keys() else None
        self._layouts = layouts.select(*_LAYOUT_KEYS).to(self.device)
        self._num_nodes, self._num_edges = self._layouts[K.NODE_CLASS].shape[-1], self._layouts[K.EDGE_MASK].shape[-1]
        self._lm_capacity = self.world.num_edges - (self.world.num_poses - 1)
        self._layouts.update(landmark_edges(self._layouts, None if not fresh_layouts else self._lm_capacity))
        self._models = models.to(self.device)
        self._target_ids = self.ontology.target_ids(targets).to(self.device)
        if not self.fresh_layouts:
            lm_prob = self._landmark_probs(self._layouts[K.NODE_CLASS], self._layouts[K.POSE_MASK], self._models)
            self._bank_probs = (lm_prob, -torch.expm1(torch.log1p(-lm_prob).sum(-1)))
            if not (self._bank_probs[1] > 0).any(-1).all():  # checked once here, not at every reset
                raise self._no_target_error("target class")
            # the nodes that can hold an object in some map of the bank: the only ones a spawn draws for
            self._spawn_cols = rows_any((lm_prob > 0).flatten(0, 1).T).nonzero().squeeze(-1)
        self._episodes = torch.zeros(batch_size, dtype=torch.long, device=self.device)
        self._id_table = torch.tensor(self.env_ids, dtype=torch.long, device=self.device)
        self._row_bank = torch.zeros(batch_size, dtype=torch.long, device=self.device)
        self._state: TensorDict | None = None
        self.start_pose, self.travel_cost, self.track_path = self._check_path_args(start_pose, travel_cost, track_path)
        #: whether moves are measured (start pose, travel cost or tracking requested)
        self._paths = self.track_path or self.travel_cost != 0.0 or self.start_pose is not None
        if self._paths and not self.fresh_layouts:
            self._setup_bank_metric(None if edge_length is None else edge_length.to(self.device))
        self._make_spec()
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_spec(self):
        B, N, E, C = self.batch_size[0], self._num_nodes, self._num_edges, len(self.ontology.classes)
        mask = lambda: Binary(n=N, shape=(B, N), dtype=torch.bool, device=self.device)  # noqa: E731
        # ids are Categorical specs (values 0..n-1): Bounded [B, N] specs would also be right, but TorchRL
        # compares their full low/high tensors when it sets the batch size (tens of ms per env at B=1000)
        obs = {
            K.NODE_CLASS: Categorical(C, shape=(B, N), dtype=torch.long, device=self.device),
            K.NODE_MASK: mask(),
            K.POSE_MASK: mask(),
            K.EDGE_INDEX: Categorical(N, shape=(B, 2, E), dtype=torch.long, device=self.device),
            K.EDGE_MASK: Binary(n=E, shape=(B, E), dtype=torch.bool, device=self.device),
            K.TARGET: Categorical(C, shape=(B,), dtype=torch.long, device=self.device),
            K.ACTION_MASK: mask(),
            K.STEP_COUNT: Categorical(self.budget + 1, shape=(B, 1), dtype=torch.long, device=self.device),
        }
        if self.privileged:
            for key in self.privileged_keys:
                obs[key] = Bounded(0.0, 1.0, shape=(B, N), dtype=torch.float32, device=self.device)
        if self.track_path:
            obs[K.CURRENT_POSE] = Bounded(-1, N - 1, shape=(B,), dtype=torch.long, device=self.device)
            obs[K.DISTANCE] = Unbounded(shape=(B, 1), dtype=torch.float32, device=self.device)
        self.observation_spec = Composite(obs, shape=(B,), device=self.device)
        self.action_spec = Categorical(N, shape=(B,), dtype=torch.long, device=self.device)
        self.reward_spec = Unbounded(shape=(B, 1), dtype=torch.float32, device=self.device)
        done = lambda: Categorical(2, shape=(B, 1), dtype=torch.bool, device=self.device)  # noqa: E731
        self.done_spec = Composite(
            {K.DONE: done(), K.TERMINATED: done(), K.TRUNCATED: done()}, shape=(B,), device=self.device
        )

    def _check_layouts(self, layouts: TensorDictBase) -> TensorDictBase:
        missing = [k for k in _LAYOUT_KEYS if k not in layouts.keys()]
        if missing:
            raise KeysRLError(f"layouts lack the keys {missing}; build them with SemanticMap.to_layout().")
        if self.fresh_layouts:
            raise ConfigError("env.fresh_layouts", True, "false when fixed layouts are given", "set env.fresh_layouts=false")
        M = layouts.batch_size[0]
        if M not in (1, len(self.env_ids)):
            raise ConfigError("env_id", self.env_ids, f"1 or {M} ids for {M} layouts (one hidden model per layout)")
        if M == 1 and len(self.env_ids) > 1:
            layouts = layouts.expand(len(self.env_ids)).clone()
        C = len(self.ontology.classes)
        extra = layouts[K.NODE_CLASS][layouts[K.NODE_CLASS] >= C].unique().tolist()
        if extra:
            raise KeysRLError(
                f"layouts use class ids {extra}, which ontology {self.ontology.name!r} does not define (it has {C} "
                "classes); the hidden spawn model has no entry for them. Load the map with "
                "load_map(..., allow_extra_classes=False) to see which landmark classes are unknown."
            )
        return layouts

    def _check_path_args(self, start_pose, travel_cost, track_path):
        if not isinstance(track_path, bool):
            raise ConfigError("env.track_path", track_path, "true or false")
        number = isinstance(travel_cost, (int, float)) and not isinstance(travel_cost, bool)
        if not number or not math.isfinite(travel_cost) or travel_cost < 0:
            raise ConfigError("env.travel_cost", travel_cost, "a finite number >= 0 (reward -= travel_cost * distance)",
                              "e.g. env.travel_cost=0.01, or 0 for the paper's reward")
        if start_pose is None or start_pose == "random":
            return start_pose, float(travel_cost), track_path
        fix = ("env.start_pose=random, env.start_pose=null, or the node index of a pose (for the pose ids of a map "
               "file: SemanticMap.pose_index(id))")
        if isinstance(start_pose, bool) or not isinstance(start_pose, int):
            raise ConfigError("env.start_pose", start_pose, "null, 'random' or a pose node index (an integer)", fix)
        if self.fresh_layouts:
            ok = 0 <= start_pose < self.world.num_poses
            what = f"a pose node index in [0, {self.world.num_poses})"
        else:
            ok = 0 <= start_pose < self._num_nodes and bool(self._layouts[K.POSE_MASK][:, start_pose].all())
            what = "the node index of a pose in every layout"
        if not ok:
            raise ConfigError("env.start_pose", start_pose, what, fix)
        return start_pose, float(travel_cost), track_path

    def _setup_bank_metric(self, edge_length: torch.Tensor | None) -> None:
        """Chain coordinates of the fixed layouts; a connectivity check for the others (their tables come lazily)."""
        from keys_rl.envs.graph import pose_distances

        self._bank_edge_length = edge_length
        self._bank_coord, self._bank_chain = chain_coordinates(self._layouts, edge_length)
        self._pair_tables: dict[int, tuple[torch.Tensor, torch.Tensor]] = {}
        self._any_general = not bool(self._bank_chain.all())
        # identical layouts (one map file for many ids) share one connectivity check and one table
        self._table_row: dict[int, int] = {}
        first: dict[tuple, int] = {}
        for m in (~self._bank_chain).nonzero().squeeze(-1).tolist():
            row = self._bank_row(m)
            key = tuple(row.get(k).cpu().numpy().tobytes() for k in sorted(row.keys()))
            self._table_row[m] = first.setdefault(key, m)
            if self._table_row[m] != m:
                continue
            pose = row[K.POSE_MASK][0]
            dist = pose_distances(row, int(pose.nonzero()[0, 0]))[0]
            cut = pose & torch.isinf(dist)
            if cut.any():
                raise KeysRLError(
                    f"the layout of environment id {self.env_ids[m]} (row {m}) has {int(cut.sum())} of its "
                    f"{int(pose.sum())} poses unreachable from pose node {int(pose.nonzero()[0, 0])} (e.g. node "
                    f"{int(cut.nonzero()[0, 0])}): path lengths need a connected pose graph. Fix: add the missing "
                    "pose–pose edges to the map, or turn path tracking off (start_pose=None, travel_cost=0, "
                    "track_path=False; eval.path=false for python -m keys_rl.evaluate)."
                )

    def _bank_row(self, m: int) -> TensorDict:
        row = self._layouts[m:m + 1].select(K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK)
        if self._bank_edge_length is not None:
            row.set(K.EDGE_LENGTH, self._bank_edge_length[m:m + 1])
        return row

    def _pair_table(self, m: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``(rank [N], dist [P_m, P_m])`` of bank row ``m``: pose rank of every node (-1: not a pose), all-pairs."""
        m = self._table_row[m]
        if m not in self._pair_tables:
            row = self._bank_row(m)[0]
            pose = row[K.POSE_MASK]
            rank = torch.where(pose, pose.cumsum(0) - 1, -1)
            src, dst = row[K.EDGE_INDEX]
            keep = row[K.EDGE_MASK] & pose[src] & pose[dst]
            if K.EDGE_LENGTH in row.keys():
                w = row[K.EDGE_LENGTH][keep]
            else:
                w = torch.ones(int(keep.sum()), device=self.device)
            self._pair_tables[m] = (rank, _all_pairs(int(pose.sum()), rank[src[keep]], rank[dst[keep]], w))
        return self._pair_tables[m]

    def _distances(self, coord: torch.Tensor, bank: torch.Tensor | None, source: torch.Tensor) -> torch.Tensor:
        """``[n, N]`` geodesic distances from pose node ``source [n]`` to every node (``inf``: not a pose)."""
        d = (coord - coord.gather(1, source[:, None])).abs().nan_to_num(nan=math.inf)
        if bank is not None and self._any_general:
            rows = (~self._bank_chain[bank]).nonzero().squeeze(-1)
            for m in bank[rows].unique().tolist():
                r = rows[bank[rows] == m]
                rank, table = self._pair_table(m)
                out = torch.full((len(r), d.shape[1]), math.inf, device=d.device)
                pose = rank >= 0
                out[:, pose] = table[rank[source[r]]]
                d[r] = out
        return d

    def _move_length(self, coord: torch.Tensor, bank: torch.Tensor | None, src: torch.Tensor,
                     dst: torch.Tensor) -> torch.Tensor:
        """``[n]`` geodesic distance between pose nodes ``src [n]`` and ``dst [n]``."""
        d = (coord.gather(1, dst[:, None]) - coord.gather(1, src[:, None])).abs().squeeze(1)
        if bank is not None and self._any_general:
            rows = (~self._bank_chain[bank]).nonzero().squeeze(-1)
            for m in bank[rows].unique().tolist():
                r = rows[bank[rows] == m]
                rank, table = self._pair_table(m)
                d[r] = table[rank[src[r]], rank[dst[r]]]
        return d

    def _path_state(self, layouts: TensorDict, bank: torch.Tensor | None, found: torch.Tensor) -> dict:
        """Start pose, chain coordinates and shortest path to the target of new episodes."""
        n = found.shape[0]
        if bank is None:
            coord, chain = chain_coordinates(layouts)
            if not chain.all():
                raise KeysRLError(
                    "path tracking on fresh layouts needs the generator's pose chain (pose i joined to pose i+1 and "
                    "nothing else), and a generated layout breaks it. Fix: use fixed layouts (env.fresh_layouts=false)."
                )
        else:
            coord = self._bank_coord[bank]
        pose = layouts[K.POSE_MASK]
        if self.start_pose is None:
            start = torch.full((n,), -1, dtype=torch.long, device=self.device)
            optimal = torch.zeros(n, device=self.device)
        else:
            if self.start_pose == "random":  # one uniform number per row
                start = uniform_choice(pose, self._start_rng)
            else:
                start = torch.full((n,), self.start_pose, dtype=torch.long, device=self.device)
            dist = self._distances(coord, bank, start)
            optimal = -masked_max(-dist, found).squeeze(-1)  # the nearest pose that sees the target
        return {"pose_coord": coord, "position": start, "optimal": optimal,
                "moved": torch.zeros(n, 1, device=self.device)}

    def _set_seed(self, seed: int | None):
        seed = int(seed) if seed is not None else torch.seed()
        self._rng = torch.Generator(device=self.device)
        self._rng.manual_seed(seed)
        self._start_rng = torch.Generator(device=self.device)
        self._start_rng.manual_seed((seed * _START_SEED_MIX + 1) % (2**63 - 1))

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        self._reset_state(tensordict)
        return self._observation(self._state, torch.zeros(self.batch_size[0], 1, dtype=torch.bool, device=self.device))

    def _reset_state(self, tensordict: TensorDictBase | None = None) -> None:
        """Starts new episodes in the rows ``tensordict["_reset"]`` marks (all rows without it): updates the state."""
        B = self.batch_size[0]
        rows = None  # every row (also at the first reset: there is no state to keep yet)
        if self._state is not None and tensordict is not None and "_reset" in tensordict.keys():
            rows = tensordict.get("_reset").reshape(B)
        idx, layouts, draws = self._new_episodes(rows)
        episode = self._episode_state(layouts, *draws)
        if self._paths:
            bank = None if self.fresh_layouts else self._row_bank[idx]
            episode.update(self._path_state(layouts, bank, episode["found"]))
        if self._state is None or len(idx) == B:  # every row: the new episodes are the state
            self._state = episode
        else:  # out of place: tensors handed out in earlier observations stay intact
            self._state = self._state.clone(False)
            for key, value in episode.items():
                self._state.set(key, self._state.get(key).index_put((idx,), value))

    def _new_episodes(self, rows: torch.Tensor | None = None) -> tuple[torch.Tensor, TensorDict, tuple]:
        """The random part of a reset of the rows ``rows`` marks (None: every row): ``(row ids, layouts, draws)``.

        Advances the rows' episode counters and draws their layouts (a fresh map each,
        or their environment id's) and :meth:`_spawn_draws`; :meth:`_episode_state` of
        the layouts and draws is the rows' new state. Nothing else draws from the env's
        generator, so a stack of envs (:class:`keys_rl.envs.AgentStackEnv`) draws each
        member's episodes with that member's generator and builds their states once.
        """
        B = self.batch_size[0]
        if rows is None:
            rows = torch.ones(B, dtype=torch.bool, device=self.device)
        idx = rows.nonzero().squeeze(-1)
        bank = (idx + self._episodes[idx] * B) % len(self.env_ids)
        self._episodes = self._episodes + rows
        self._row_bank = self._row_bank.index_put((idx,), bank)
        if self.fresh_layouts:
            layouts = generate_layouts(len(idx), self.world, self.ontology, self._rng).select(*_LAYOUT_KEYS)
            layouts.update(landmark_edges(layouts, self._lm_capacity))
        else:  # one layout (a single id): every row shows it, as broadcast views instead of copies
            layouts = self._layouts.expand(len(idx)) if self._layouts.batch_size[0] == 1 else self._layouts[bank]
        return idx, layouts, self._spawn_draws(layouts, bank)

    def _spawn_draws(self, layouts: TensorDict, bank: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Spawns the episodes' target objects on ``layouts`` by the hidden model: ``(choice, spawned, prob)``.

        Every landmark spawns every allowed target independently; the episode's target
        is uniform among the classes with at least one instance. Only the chosen
        class's objects matter, so this samples the same joint law in three cheaper
        steps: which classes are present (``P(present) = 1 - prod(1 - P)``), the
        target among them, then its objects conditioned on at least one instance.

        Returns the chosen target's index in the target set ``[n]``, the nodes holding
        one of its objects ``[n, N]`` and their probabilities ``P(target | node) [n, N]``.
        ``bank [n]``: the rows' environment ids (their hidden models; with fixed layouts
        also their maps, whose tables are precomputed per id).
        """
        n, N = layouts.batch_size[0], self._num_nodes
        if self.fresh_layouts:  # fresh generator maps: landmarks live in slots [P, N)
            P = self.world.num_poses
            lm_prob = self._landmark_probs(layouts[K.NODE_CLASS][:, P:], layouts[K.POSE_MASK][:, P:],
                                           self._models[bank])  # [n, T, L]
            p_present = -torch.expm1(torch.log1p(-lm_prob).sum(-1))  # [n, T]
            present = self._draw_until_any(p_present, "target class")
        else:  # fixed layouts: both precomputed per environment id (each id's map was checked to hold a target)
            lm_prob, p_present = self._bank_probs
            present = self._draw_until_any(p_present[bank], "target class", checked=True)
        choice = torch.rand(present.shape, generator=self._rng, device=self.device).masked_fill_(~present, -1).argmax(-1)
        # a present class has P(present) > 0, so some landmark holds it with P > 0: the draw below cannot fail
        if self.fresh_layouts:  # the objects' draws: landmark slots only (poses never hold one)
            prob = lm_prob[torch.arange(n, device=self.device), choice]  # [n, N - P]
            spawned = torch.nn.functional.pad(self._draw_until_any(prob, "target object", checked=True), (P, 0))
            prob = torch.nn.functional.pad(prob, (P, 0))  # [n, N]
        else:
            prob, cols = lm_prob[bank, choice], self._spawn_cols
            spawned = torch.zeros(n, N, dtype=torch.bool, device=self.device)
            spawned[:, cols] = self._draw_until_any(prob[:, cols], "target object", checked=True)
        return choice, spawned, prob

    def _episode_state(self, layouts: TensorDict, choice: torch.Tensor, spawned: torch.Tensor, prob: torch.Tensor
                       ) -> TensorDict:
        """The state of new episodes on ``layouts`` from :meth:`_spawn_draws` (no random numbers drawn)."""
        n, N = layouts.batch_size[0], self._num_nodes
        state = layouts.clone(False)
        pose = layouts[K.POSE_MASK]
        state.update(
            {
                K.TARGET: self._target_ids[choice],
                "found": poses_seeing(layouts, spawned),
                "visited": torch.zeros(n, N, dtype=torch.bool, device=self.device),
                "unvisited": pose.sum(-1, keepdim=True),  # poses not visited yet (a count)
                K.STEP_COUNT: torch.zeros(n, 1, dtype=torch.long, device=self.device),
            }
        )
        if self.privileged:  # per landmark -> pose edge: P(target at its landmark), and log(1 - P)
            edge_prob = prob.gather(1, layouts["lm_src"]) * layouts["lm_edge_mask"]
            state["edge_prob"], state["edge_log_miss"] = edge_prob, torch.log1p(-edge_prob)
            state["checked"] = torch.zeros(n, N, dtype=torch.bool, device=self.device)
            if K.ORACLE_PAPER in self.privileged_keys:  # fixed within the episode (no posterior update)
                state["paper_score"] = torch.zeros(n, N, device=self.device).scatter_reduce(
                    1, layouts["lm_dst"], edge_prob, "amax")
        return state

    def _landmark_probs(self, node_class: torch.Tensor, pose_mask: torch.Tensor, models: torch.Tensor) -> torch.Tensor:
        """``[n, T, N]``: ``P(target t | class of node)`` on landmark nodes, 0 elsewhere."""
        cls = torch.where(pose_mask, 0, node_class)  # class 0 never holds a target
        T = len(self._target_ids)
        return models[:, self._target_ids].gather(2, cls[:, None].expand(-1, T, -1))

    def _draw_until_any(self, prob: torch.Tensor, what: str, checked: bool = False) -> torch.Tensor:
        """Bernoulli draws of ``prob [n, K]`` conditioned on at least one success per row.

        ``checked``: every row is known to have a positive probability (else that is checked first).
        """
        if not checked and not (prob > 0).any(-1).all():
            raise self._no_target_error(what)
        out = torch.rand(prob.shape, generator=self._rng, device=self.device) < prob
        redo = ~rows_any(out)
        while redo.any():  # rejection sampling on the rows with no success
            rows = redo.nonzero().squeeze(-1)
            out[rows] = torch.rand((len(rows), prob.shape[1]), generator=self._rng, device=self.device) < prob[rows]
            redo = ~rows_any(out)
        return out

    def _no_target_error(self, what: str) -> KeysRLError:
        return KeysRLError(
            f"some maps cannot hold any {self.target_set} {what}: none of their furniture appears in the "
            "ontology's spawn rules. Use more landmarks (env.world.landmarks_min) or another ontology."
        )

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        played = tensordict.get("_step", None)  # TorchRL's partial steps: the rows that play this step
        if played is not None:
            played = played.reshape(-1)
            # mostly finished: step only the playing rows (CPU only: elsewhere counting them would wait for the device)
            if host_reads_are_cheap(played) and self.steps_partially(int(played.sum())):
                return self._partial_step(tensordict, played)
        return self._full_step(tensordict, played)

    def steps_partially(self, playing: int) -> bool:
        """Whether a step with ``playing`` of the batch's rows in ``"_step"`` computes only those rows."""
        B = self.batch_size[0]
        return B >= _PARTIAL_STEP_MIN_ROWS and playing <= _PARTIAL_STEP_MAX_SHARE * B

    def _partial_step(self, tensordict: TensorDictBase, played: torch.Tensor) -> TensorDictBase:
        """:meth:`_full_step` of the rows ``played`` marks; the other rows keep their state and show their last
        observation (zero reward).

        The rows a batched rollout no longer plays (``"_step"``: their episodes are over)
        cost nothing: late in an evaluation wave of 1000 episodes a few rows still play.
        The played rows get exactly what a full step gives them.
        """
        idx = played.nonzero().squeeze(-1)
        full = self._state
        self._state = full[idx]
        try:
            sub = self._full_step(tensordict.select(*self.full_action_spec.keys(True, True))[idx])
            stepped = self._state
        finally:
            self._state = full
        state = full.clone(False)
        for key in stepped.keys():  # entries a step changes: the episode-static ones are left as they are
            if key not in _EPISODE_STATIC_STATE:
                state.set(key, full.get(key).index_put((idx,), stepped.get(key)))
        self._state = state
        out = tensordict.select(*sub.keys(True, True), strict=False).exclude(K.REWARD).clone(False)
        for key in sub.keys(True, True):
            if key in _EPISODE_STATIC_STATE:  # the map and the target: the state's own (unindexed) entries
                out.set(key, state.get(key))
                continue
            value = sub.get(key)
            base = out.get(key, None)
            if base is None:  # first seen this step (reward): zeros for the rows that do not play
                base = torch.zeros((played.numel(), *value.shape[1:]), dtype=value.dtype, device=value.device)
            out.set(key, base.index_put((idx,), value))
        return out

    def _full_step(self, tensordict: TensorDictBase, played: torch.Tensor | None = None) -> TensorDictBase:
        s = self._state
        action = tensordict.get(K.ACTION).reshape(-1, 1)
        if self.validate_actions:
            allowed = s[K.ACTION_MASK].gather(1, action)  # the mask the last observation showed
            if played is not None:  # rows that do not play this step may hold any action
                allowed = allowed | ~played[:, None]
            if not host_reads_are_cheap(allowed):  # checked on the device, without waiting for it (no message)
                torch._assert_async(allowed.all())
            elif not allowed.all():
                bad = (~allowed.squeeze(1)).nonzero().squeeze(-1)[:5].tolist()
                raise KeysRLError(
                    f"actions {action.squeeze(1)[bad].tolist()} in batch rows {bad} are masked out by "
                    "'action_mask' (landmark or already visited pose). Sample actions with the mask, "
                    "e.g. MaskedCategorical(logits, mask=td['action_mask'])."
                )
        # the state's container is updated in place, its tensors are replaced (never written to): tensors handed out
        # in earlier observations stay intact (a partial step works on an indexed copy of the state)
        hit = s["found"].gather(1, action)
        first_visit = s[K.POSE_MASK].gather(1, action) & ~s["visited"].gather(1, action)
        s["unvisited"] = s["unvisited"] - first_visit.long()
        s["visited"] = s["visited"].scatter(1, action, True)
        s[K.STEP_COUNT] = s[K.STEP_COUNT] + 1
        if self._paths:  # travel from the current pose (none yet: the first goal is free)
            pos = s["position"]
            bank = None if self.fresh_layouts else self._row_bank
            length = self._move_length(s["pose_coord"], bank, pos.clamp_min(0), action.squeeze(1))
            s["moved"] = torch.where(pos >= 0, length, 0.0)[:, None]
            s["position"] = action.squeeze(1)
        if self.privileged:  # landmarks seen from the chosen pose are now known to be empty
            seen = (s["lm_dst"] == action) & s["lm_edge_mask"]
            s["checked"] = s["checked"].scatter_reduce(1, s["lm_src"], seen, "amax")
        exhausted = s["unvisited"] == 0
        truncated = ~hit & ((s[K.STEP_COUNT] >= self.budget) | exhausted)
        out = self._observation(s, hit | truncated, hit, truncated)
        reward = hit.float()
        if self.travel_cost != 0.0:
            reward = reward - self.travel_cost * s["moved"]
        out.set(K.REWARD, reward)
        return out

    # ------------------------------------------------------------ observation
    def _action_mask(self, s: TensorDict) -> torch.Tensor:
        if not self.mask_visited:
            return s[K.POSE_MASK]
        mask = s[K.POSE_MASK] & ~s["visited"]  # bitwise ops (see keys_rl.masks)
        exhausted = s["unvisited"] == 0  # [B, 1]
        if not host_reads_are_cheap(mask) or bool(exhausted.any()):  # (a broadcast op over [B, N] costs ~15x more)
            # every pose visited (the episode is over): all poses, so the mask is never empty
            mask = mask | (s[K.POSE_MASK] & exhausted)
        return mask

    def _observation(self, s, done, terminated=None, truncated=None) -> TensorDict:
        terminated = done if terminated is None else terminated
        truncated = done if truncated is None else truncated
        out = s.select(*_LAYOUT_KEYS, K.TARGET, K.STEP_COUNT)
        s[K.ACTION_MASK] = mask = self._action_mask(s)  # kept in the state: validation and rand_action reuse it
        out.update({K.ACTION_MASK: mask, K.DONE: done, K.TERMINATED: terminated, K.TRUNCATED: truncated})
        if self.privileged:
            out.update(self._oracle_scores(s))
        if self.track_path:
            out.update({K.CURRENT_POSE: s["position"], K.DISTANCE: s["moved"]})
        return out

    def _oracle_scores(self, s: TensorDict) -> dict:
        """Exact posterior per pose (landmarks seen from visited poses are known empty) and the paper's max."""
        out = {}
        if K.ORACLE_PROB in self.privileged_keys:  # (every edge ends at a pose: landmarks get 0)
            open_ = (~s["checked"]).gather(1, s["lm_src"]).view(torch.uint8)
            log_miss = torch.zeros_like(s["checked"], dtype=s["edge_log_miss"].dtype).scatter_add(
                1, s["lm_dst"], s["edge_log_miss"] * open_)
            out[K.ORACLE_PROB] = -torch.expm1(log_miss)
        if K.ORACLE_PAPER in self.privileged_keys:
            out[K.ORACLE_PAPER] = s["paper_score"]
        return out

    # ------------------------------------------------------------- utilities
    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """A uniformly random allowed action (respects ``action_mask``)."""
        if tensordict is None or K.ACTION_MASK not in tensordict.keys():
            mask = self._state[K.ACTION_MASK] if self._state is not None else None
        else:
            mask = tensordict.get(K.ACTION_MASK)
        if mask is None:
            return super().rand_action(tensordict)
        action = uniform_choice(mask)
        if tensordict is None:
            return TensorDict({K.ACTION: action}, batch_size=self.batch_size, device=self.device)
        tensordict.set(K.ACTION, action)
        return tensordict

    @property
    def current_env_ids(self) -> torch.Tensor:
        """``[B]`` int64: the environment id of the episode each row plays now (its ``P``,
        and its layout unless ``fresh_layouts``)."""
        return self._id_table[self._row_bank]

    @property
    def optimal_path_length(self) -> torch.Tensor:
        """``[B]`` float: per row, the geodesic distance from the current episode's start pose to
        the nearest pose that sees an instance of its target (0 when ``start_pose`` is None:
        the first goal is free). Privileged information, for metrics such as SPL.

        Raises:
            KeysRLError: path tracking is off, or no episode has started.
        """
        if not self._paths or self._state is None:
            raise KeysRLError("optimal_path_length needs path tracking and a reset: build the env with "
                              "track_path=True (or a start_pose / travel_cost) and call reset() first.")
        return self._state["optimal"]

    @property
    def num_classes(self) -> int:
        return len(self.ontology.classes)


def poses_seeing(layouts: TensorDictBase, node_flag: torch.Tensor) -> torch.Tensor:
    """``[n, N]`` bool: the pose sees at least one landmark whose ``node_flag [n, N]`` is set.

    ``layouts`` must carry the packed edges of :func:`landmark_edges`.
    """
    hit = node_flag.gather(1, layouts["lm_src"]) & layouts["lm_edge_mask"]
    return torch.zeros_like(node_flag).scatter_reduce(1, layouts["lm_dst"], hit, "amax")


#: evaluation sets: name -> (which ids, which targets)
ENV_SETS = {
    "train": ("train", "seen"),  # the training environment's own layout and P, fresh spawns
    "unseen_env": ("held_out", "seen"),  # layouts and P of held-out ids
    "unseen_classes": ("held_out", "unseen"),  # unseen targets in held-out environments
}


def held_out_ids(env_cfg) -> list[int]:
    """The held-out environment ids of ``env_cfg.unseen_ids`` (``{start, count}``)."""
    u = env_cfg["unseen_ids"]
    start, count = u["start"], u["count"]
    for name, v in (("start", start), ("count", count)):
        if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "count" else 0):
            raise ConfigError(f"env.unseen_ids.{name}", v, "a non-negative integer (count >= 1)")
    return list(range(start, start + count))


_UNSET = object()


def make_env(env_cfg, env_set: str = "train", *, batch_size: int | None = None, seed: int = 0,
             device="cpu", privileged: bool | Sequence[str] = False, fresh_layouts: bool | None = None,
             layouts: TensorDictBase | None = None, start_pose=_UNSET, travel_cost: float | None = None,
             track_path: bool = False) -> SemanticMapEnv:
    """Builds the env of an ``env`` config node (``conf/env/*.yaml``) for one evaluation set.

    Args:
        env_cfg: mapping with ``id``, ``batch_size``, ``budget``, ``mask_visited``,
            ``fresh_layouts``, ``ontology``, ``unseen_ids``, ``world``, and optionally
            ``start_pose`` (default None) and ``travel_cost`` (default 0).
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"`` (:data:`ENV_SETS`).
        batch_size, fresh_layouts, start_pose, travel_cost: override the config's values.
        layouts: fixed map layouts for the set's ids (:class:`SemanticMapEnv` ``layouts``).
        track_path: see :class:`SemanticMapEnv`.

    Example:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.load("conf/env/paper.yaml")
        >>> make_env(cfg, "unseen_env", batch_size=2).env_ids[:3]
        [1000, 1001, 1002]
    """
    if env_set not in ENV_SETS:
        import difflib

        raise ConfigError("eval.env_set", env_set, f"one of {list(ENV_SETS)}",
                          f"did you mean {difflib.get_close_matches(env_set, ENV_SETS, n=1) or list(ENV_SETS)}?")
    ids, targets = ENV_SETS[env_set]
    train_id = env_cfg["id"]
    if isinstance(train_id, bool) or not isinstance(train_id, int) or train_id < 0:
        raise ConfigError("env.id", train_id, "a non-negative integer environment id", "e.g. env.id=7")
    held = held_out_ids(env_cfg)
    if train_id in held:
        raise ConfigError("env.id", train_id, f"an id outside the held-out range {held[0]}..{held[-1]}",
                          "pick another env.id or move env.unseen_ids.start")
    return SemanticMapEnv(
        batch_size=env_cfg["batch_size"] if batch_size is None else batch_size,
        env_id=train_id if ids == "train" else held,
        targets=targets,
        fresh_layouts=env_cfg["fresh_layouts"] if fresh_layouts is None else fresh_layouts,
        budget=env_cfg["budget"],
        mask_visited=env_cfg["mask_visited"],
        privileged=privileged,
        world=env_cfg["world"],
        ontology=env_cfg["ontology"],
        seed=seed,
        device=device,
        layouts=layouts,
        start_pose=env_cfg.get("start_pose") if start_pose is _UNSET else start_pose,
        travel_cost=(env_cfg.get("travel_cost") or 0.0) if travel_cost is None else travel_cost,
        track_path=track_path,
    )
