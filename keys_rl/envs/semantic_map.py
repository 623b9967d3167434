"""``SemanticMapEnv``: object search on semantic graph maps as a batched TorchRL env.

Each of the ``B`` rows of the batch is one episode: a map (pose nodes + furniture
landmarks), target objects spawned near furniture by the environment's hidden model
``P`` (:mod:`keys_rl.world.spawn`), and a target class that has at least one instance in
the map. The agent picks a pose node per step (``action`` = node index); the episode
ends successfully when the chosen pose sees an instance of the target (reward 1,
``terminated``) or unsuccessfully after ``budget`` goals (``truncated``).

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

Paths (optional; the defaults leave the env exactly as without them). A move from pose
``u`` to the next goal ``v`` travels the geodesic distance :math:`d(u, v)` on the pose
graph (:mod:`keys_rl.envs.geometry`), looked up, never searched per step
(:mod:`keys_rl.envs.paths`). ``start_pose`` puts the robot somewhere at every reset (a
random one comes from a generator of its own: maps, targets and spawns stay those of the
same seed without it), ``travel_cost`` charges ``travel_cost * d(u, v)`` per step (the
paper's future work, "reward the shortest path length"), ``track_path`` observes the path,
and :attr:`SemanticMapEnv.optimal_path_length` is the ``l`` of SPL.

When few rows of a large batch still play, a step computes only those (:mod:`keys_rl.envs.partial_step`).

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

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from keys_rl import keys as K
from keys_rl.envs.cache import cached_environment
from keys_rl.envs.checks import (LAYOUT_KEYS as _LAYOUT_KEYS, check_actions, check_compact, check_path_args,
                                 check_seed, check_sizes, checked_layouts, privileged_keys)
from keys_rl.envs.geometry import landmark_edges, poses_seeing
from keys_rl.envs.oracles import ORACLE_STATE, blind_state, oracle_scores, oracle_state
from keys_rl.envs.partial_step import partial_step, steps_partially, takes_partial_step
from keys_rl.envs.paths import PathLengths
from keys_rl.envs.specs import env_specs
from keys_rl.errors import KeysRLError
from keys_rl.masks import host_reads_are_cheap, outside, row_counts
from keys_rl.world import Ontology, SpawnSampler, WorldConfig, as_ontology, generate_layouts, visible_from

__all__ = ["EPISODE_STATIC_KEYS", "SemanticMapEnv"]

#: observation entries the env never changes within an episode (the map and the target)
EPISODE_STATIC_KEYS = (*_LAYOUT_KEYS, K.MAP_ID, K.TARGET, K.ROOM, K.EDGE_LENGTH)
# state entries no step changes (the layout, the episode's draw): a partial step leaves them as they are
_EPISODE_STATIC_STATE = frozenset((*EPISODE_STATIC_KEYS, "found", "lm_src", "lm_dst", "lm_edge_mask", *ORACLE_STATE,
                                   "pose_coord", "optimal", "bank", K.MAP_ID))
_START_SEED_MIX = 0x9E3779B97F4A7C15  # seed of the start-pose generator: a mix of the env seed


class SemanticMapEnv(EnvBase):
    """Find a target object on a semantic graph map within a budget of goals.

    Args:
        batch_size: number of parallel episodes ``B`` (default 1), as TorchRL accepts it (``8``, ``[8]``,
            ``torch.Size([8])``).
        env_id: environment id, or a sequence of ids (rows cycle through them).
        targets: ``"seen"`` (the ontology's training targets) or ``"unseen"``.
        fresh_layouts: draw a new layout every episode instead of the id's fixed one.
        budget: goals per episode (paper: 10).
        mask_visited: mask already visited poses in ``action_mask``.
        privileged: also write the oracles' scores (:mod:`keys_rl.envs.oracles`): True for
            all, or a sequence of the ones wanted (each costs compute; ``oracle_blind`` most).
        world: a :class:`~keys_rl.world.WorldConfig` or mapping of its fields.
        ontology: an :class:`~keys_rl.world.Ontology`, or a name/path for
            :meth:`Ontology.load` (default ``"paper"``).
        seed: an int (None is refused), of every draw of the env. Envs of one seed play the same episodes: give
            a ``SerialEnv`` / ``ParallelEnv``'s workers seeds of their own (``set_seed`` on the batched env does).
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
        compact: observe ``map_id`` (the row of :attr:`map_bank`) instead of the five map entries, for
            replay buffers (:class:`~keys_rl.envs.specs.MapBank` puts them back); fixed layouts only.

    Specs are TorchRL's (:mod:`keys_rl.envs.specs`): the action spec (a :class:`~keys_rl.envs.specs.NodeActionSpec`)
    carries the current ``action_mask``, so ``rand_action``, ``check_env_specs``, ``ActionMask`` and
    ``Collector(env, None)`` (its ``RandomPolicy`` holds a clone, which follows the mask) draw allowed nodes,
    from a generator of the env's own; every draw of the env (maps, spawns, targets, start poses, random
    actions) comes from its generators, seeded by ``seed`` / :meth:`set_seed`. A batched env's own spec
    (``SerialEnv``, ``ParallelEnv``) has no mask: put
    :class:`~keys_rl.envs.specs.PartialResetActionMask` outermost (``validate_actions=False`` instead makes a
    masked-out action a wasted goal: it counts, finds nothing and changes nothing else).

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
        compact: bool = False,
    ):
        batch_size = check_sizes(batch_size, budget)
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.ontology = as_ontology(ontology)
        self.world = WorldConfig.from_config(world)
        self.env_ids = [env_id] if isinstance(env_id, int) and not isinstance(env_id, bool) else list(env_id)
        self.target_set = targets
        self.fresh_layouts, self.budget = bool(fresh_layouts), budget
        self.mask_visited, self.validate_actions = mask_visited, validate_actions
        self.privileged_keys = privileged_keys(privileged)
        self.privileged = bool(self.privileged_keys)
        generated, models = cached_environment(self.env_ids, self.world, self.ontology)
        layouts = generated if layouts is None else checked_layouts(layouts, self.env_ids, self.ontology,
                                                                        self.fresh_layouts)
        edge_length = layouts.get(K.EDGE_LENGTH) if K.EDGE_LENGTH in layouts.keys() else None
        self._layouts = layouts.select(*_LAYOUT_KEYS).to(self.device)
        self._num_nodes, self._num_edges = self._layouts[K.NODE_CLASS].shape[-1], self._layouts[K.EDGE_MASK].shape[-1]
        self._lm_capacity = self.world.num_edges - (self.world.num_poses - 1)
        self._layouts.update(landmark_edges(self._layouts, None if not fresh_layouts else self._lm_capacity))
        self._models = models.to(self.device)
        self._target_ids = self.ontology.target_ids(targets).to(self.device)
        self._spawner = SpawnSampler(self._models, self._target_ids, targets, None if self.fresh_layouts else
                                     self._layouts, self.world.num_poses, self.world.instance_stays)
        self._episodes = torch.zeros(batch_size, dtype=torch.long, device=self.device)
        self._id_table = torch.tensor(self.env_ids, dtype=torch.long, device=self.device)
        self._row_bank = torch.zeros(batch_size, dtype=torch.long, device=self.device)
        self._state: TensorDict | None = None
        self.start_pose, self.travel_cost, self.track_path = check_path_args(
            start_pose, travel_cost, track_path, num_poses=self.world.num_poses,
            pose_mask=None if self.fresh_layouts else self._layouts[K.POSE_MASK])
        #: whether moves are measured (start pose, travel cost or tracking requested)
        self._paths = self.track_path or self.travel_cost != 0.0 or self.start_pose is not None
        if self._paths:
            self._lengths = PathLengths() if self.fresh_layouts else PathLengths(
                self._layouts, None if edge_length is None else edge_length.to(self.device), self.env_ids)
        self.compact = check_compact(compact, self.fresh_layouts)
        self._make_spec()
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_spec(self):
        specs = env_specs(self.batch_size[0], self._num_nodes, self._num_edges, self.num_classes, budget=self.budget,
                          privileged_keys=self.privileged_keys, track_path=self.track_path, device=self.device,
                          banked=self._layouts.batch_size[0] if self.compact else None,
                          generator=torch.Generator(device=self.device))
        self.observation_spec, self.action_spec, self.reward_spec, self.done_spec = specs
        self._action_leaf = self.action_spec  # carries the mask of the last observation (_shown)

    def _set_seed(self, seed: int):
        """Reseeds the env's generators; the next reset starts every row anew (as a fresh env with ``seed``)."""
        seed = check_seed(seed)  # (None, which TorchRL allows, would make the episodes irreproducible)
        self._seeded = (seed, getattr(self, "_seeded", (0, -1))[1] + 1)  # (seed, how many times seeded)
        self._state, self._episodes, self._fresh_maps = None, torch.zeros_like(self._episodes), 0
        self._rng = torch.Generator(device=self.device).manual_seed(seed)
        self._start_rng = torch.Generator(device=self.device).manual_seed((seed * _START_SEED_MIX + 1) % (2**63 - 1))
        # reseeded in place: copies of the action spec taken earlier (a RandomPolicy's) draw from it too
        self._action_leaf.generator.manual_seed((seed * _START_SEED_MIX + 2) % (2**63 - 1))

    def episode_seed(self) -> tuple[int, int]:
        """``(seed, count)``: the seed of the env's episodes (the last :meth:`set_seed`) and how many times it was
        seeded (:class:`~keys_rl.envs.PartialResetActionMask` asks a batched env's workers)."""
        return self._seeded

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Starts new episodes in the rows ``tensordict["_reset"]`` marks (every row without it)."""
        B = self.batch_size[0]
        rows = None  # every row (also at the first reset: there is no state to keep yet)
        if self._state is not None and tensordict is not None and "_reset" in tensordict.keys():
            rows = tensordict.get("_reset").reshape(B)
        idx, layouts, draws = self._new_episodes(rows)
        episode = self._episode_state(layouts, *draws)
        if K.ORACLE_BLIND in self.privileged_keys:
            episode.update(blind_state(self._spawner, self._row_bank[idx], layouts))
        if self._paths:
            episode.update(self._lengths.new_paths(layouts, self._row_bank[idx], episode["found"],
                                                   self.start_pose, self._start_rng))
        if self._state is None or len(idx) == B:  # every row: the new episodes are the state
            self._state = episode
        else:  # out of place: tensors handed out in earlier observations stay intact
            self._state = self._state.clone(False)
            for key, value in episode.items():
                self._state.set(key, self._state.get(key).index_put((idx,), value))
        return self._shown(self._observation(self._state, torch.zeros(B, 1, dtype=torch.bool, device=self.device)))

    def _shown(self, out: TensorDictBase) -> TensorDictBase:
        """``out``, once the action spec carries its ``action_mask`` (TorchRL's ``rand_action`` respects it)."""
        self._action_leaf.update_mask(out.get(K.ACTION_MASK))
        return out

    def _new_episodes(self, rows: torch.Tensor | None = None) -> tuple[torch.Tensor, TensorDict, tuple]:
        """The random part of a reset of the rows ``rows`` marks (None: every row): ``(row ids, layouts, draws)``.

        Advances the rows' episode counters, draws their layouts (a fresh map each, or their id's) and
        :meth:`_spawn_draws`: :meth:`_episode_state` of those is the rows' new state. Nothing else draws from the
        env's generator, so a stack (:class:`keys_rl.envs.AgentStackEnv`) draws each member's episodes alone.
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
            self._fresh_maps += len(idx)
        else:  # one layout (a single id): every row shows it, as broadcast views instead of copies
            layouts = self._layouts.expand(len(idx)) if self._layouts.batch_size[0] == 1 else self._layouts[bank]
        # the env knows which rows share a map and says so: a new id per fresh layout, else the bank's row
        layouts.set(K.MAP_ID, torch.arange(self._fresh_maps - len(idx), self._fresh_maps, device=self.device)
                    if self.fresh_layouts else bank)
        return idx, layouts, self._spawn_draws(layouts, bank)

    def _spawn_draws(self, layouts: TensorDict, bank: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(choice [n], spawned [n, N], prob [n, N])``: the target and its objects of new episodes on ``layouts``,
        drawn with the env's generator (:meth:`SpawnSampler.draw <keys_rl.world.spawn.SpawnSampler.draw>`); ``bank
        [n]``: the rows' indices in the env's ids."""
        return self._spawner.draw(self._rng, bank, layouts)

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
                # poses not visited yet (a count, once for a fixed layout)
                "unvisited": row_counts(pose),
                K.GOAL_COUNT: torch.zeros(n, 1, dtype=torch.long, device=self.device),
            }
        )
        if self.privileged:
            state.update(oracle_state(self.privileged_keys, layouts, prob))
        return state

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        played = tensordict.get("_step", None)  # TorchRL's partial steps: the rows that play this step
        if played is not None:
            played = played.reshape(-1)
            if takes_partial_step(played):  # few rows still play (and counting them costs no device wait)
                return self._shown(self._partial_step(tensordict, played))
        return self._shown(self._full_step(self._state, tensordict, played))

    def steps_partially(self, playing: int) -> bool:
        """Whether a step with ``playing`` of the batch's rows in ``"_step"`` computes only those rows (on CPU)."""
        return steps_partially(self.batch_size[0], playing)

    def _partial_step(self, tensordict: TensorDictBase, played: torch.Tensor) -> TensorDictBase:
        """:meth:`_full_step` of the rows ``played`` marks only (:func:`~keys_rl.envs.partial_step.partial_step`)."""
        out, self._state = partial_step(self._full_step, self._state, tensordict, played,
                                        self.full_action_spec.keys(True, True), _EPISODE_STATIC_STATE)
        return out

    def _full_step(self, s: TensorDict, tensordict: TensorDictBase, played: torch.Tensor | None = None
                   ) -> TensorDictBase:
        """One step of every row of state ``s`` (updated); ``played``: the rows whose actions are checked."""
        action = tensordict.get(K.ACTION).reshape(-1, 1)
        if self.validate_actions:
            check_actions(s[K.ACTION_MASK], action, played)
        # the state's container is updated in place, its tensors are replaced (never written to): tensors handed out
        # in earlier observations stay intact (a partial step works on an indexed copy of the state)
        hit = s["found"].gather(1, action)
        first_visit = s[K.POSE_MASK].gather(1, action) & ~s["visited"].gather(1, action)
        s["unvisited"] = s["unvisited"] - first_visit.long()
        s["visited"] = s["visited"].scatter(1, action, True)
        s[K.GOAL_COUNT] = s[K.GOAL_COUNT] + 1
        if self._paths:  # travel from the current pose (none yet: the first goal is free)
            pos = s["position"]
            length = self._lengths.move_length(s["pose_coord"], s["bank"], pos.clamp_min(0), action.squeeze(1))
            s["moved"] = torch.where(pos >= 0, length, 0.0)[:, None]
            s["position"] = action.squeeze(1)
        if self.privileged:  # landmarks seen from a visited pose (the chosen one now too) are known to be empty
            s["checked"] = visible_from(s["visited"], s["lm_dst"], s["lm_src"], s["lm_edge_mask"])
        exhausted = s["unvisited"] == 0
        truncated = ~hit & ((s[K.GOAL_COUNT] >= self.budget) | exhausted)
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
        mask = outside(s[K.POSE_MASK], s["visited"])  # pose & ~visited, in one uint8 op (see keys_rl.masks)
        exhausted = s["unvisited"] == 0  # [B, 1]
        if not host_reads_are_cheap(mask) or bool(exhausted.any()):  # (on CPU: no broadcast op over [B, N] when none is)
            # every pose visited (the episode is over): all poses, so the mask is never empty
            mask = mask | (s[K.POSE_MASK] & exhausted)
        return mask

    def _observation(self, s, done, terminated=None, truncated=None) -> TensorDict:
        terminated = done if terminated is None else terminated
        truncated = done if truncated is None else truncated
        out = s.select(*((K.MAP_ID,) if self.compact else (*_LAYOUT_KEYS, K.MAP_ID)), K.TARGET, K.GOAL_COUNT)
        s[K.ACTION_MASK] = mask = self._action_mask(s)  # kept in the state: validation reuses it
        out.update({K.ACTION_MASK: mask, K.DONE: done, K.TERMINATED: terminated, K.TRUNCATED: truncated})
        if self.privileged:
            out.update(oracle_scores(self.privileged_keys, s))
        if self.track_path:
            out.update({K.CURRENT_POSE: s["position"], K.DISTANCE: s["moved"]})
        return out

    # ------------------------------------------------------------- utilities
    @property
    def map_bank(self) -> TensorDict:
        """``[M]`` the env's fixed maps (its ids' layouts, or ``layouts``): ``map_id`` of compact observations
        indexes them (:class:`~keys_rl.envs.specs.MapBank`)."""
        if self.fresh_layouts:
            raise KeysRLError("fresh_layouts=True draws a new map every episode: there is no map bank.")
        return self._layouts.select(*_LAYOUT_KEYS)

    @property
    def visibility_edges(self) -> TensorDict | None:
        """``[B]`` the packed (landmark, pose) visibility edges of the maps the rows play now (``lm_src``,
        ``lm_dst``, ``lm_edge_mask`` of :func:`~keys_rl.envs.landmark_edges`); None before the first reset."""
        return None if self._state is None else self._state.select("lm_src", "lm_dst", "lm_edge_mask")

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
        """Rows of the class table ``node_class`` indexes: the ontology's classes, then a map's extra classes."""
        return max(len(self.ontology.classes), int(self._layouts[K.NODE_CLASS].max()) + 1)
