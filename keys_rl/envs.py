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

Example:
    >>> from keys_rl import SemanticMapEnv
    >>> env = SemanticMapEnv(batch_size=4, env_id=3, seed=0)
    >>> td = env.rollout(10)
    >>> td["next", "reward"].shape
    torch.Size([4, 10, 1])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from keys_rl import keys as K
from keys_rl.errors import ConfigError, KeysRLError
from keys_rl.ontology import Ontology
from keys_rl.world import WorldConfig, environment, generate_layouts

_LAYOUT_KEYS = (K.NODE_CLASS, K.NODE_MASK, K.POSE_MASK, K.EDGE_INDEX, K.EDGE_MASK)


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
        privileged: also write ``oracle_prob`` / ``oracle_paper`` (for the oracles).
        world: a :class:`~keys_rl.world.WorldConfig` or mapping of its fields.
        ontology: an :class:`~keys_rl.ontology.Ontology`, or a name/path for
            :meth:`Ontology.load` (default ``"paper"``).
        seed: seed of the env's generator (target spawns, target choice, fresh layouts).
        device: torch device of every tensor.
        validate_actions: raise on an action outside ``action_mask``.
        layouts: optional ``[M]`` TensorDict of fixed maps in the layout format of
            :func:`keys_rl.world.generate_layouts` (e.g. ``SemanticMap.to_layout()`` of a
            map file), used instead of the ids' generated layouts; the hidden spawn
            models still come from ``env_id`` (``M`` is 1 or ``len(env_id)``).

    ``SemanticMapEnv()`` is the paper's environment 0 with batch size 1.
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
        privileged: bool = False,
        world: WorldConfig | dict | None = None,
        ontology: Ontology | str | None = None,
        seed: int = 0,
        device: torch.device | str = "cpu",
        validate_actions: bool = True,
        layouts: TensorDictBase | None = None,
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
        self.mask_visited, self.privileged, self.validate_actions = mask_visited, privileged, validate_actions
        generated, models = environment(self.env_ids, self.world, self.ontology)
        layouts = generated if layouts is None else self._check_layouts(layouts)
        self._layouts = layouts.select(*_LAYOUT_KEYS).to(self.device)
        self._num_nodes, self._num_edges = self._layouts[K.NODE_CLASS].shape[-1], self._layouts[K.EDGE_MASK].shape[-1]
        self._lm_capacity = self.world.num_edges - (self.world.num_poses - 1)
        self._layouts.update(landmark_edges(self._layouts, None if not fresh_layouts else self._lm_capacity))
        self._models = models.to(self.device)
        self._target_ids = self.ontology.target_ids(targets).to(self.device)
        if not self.fresh_layouts:
            lm_prob = self._landmark_probs(self._layouts[K.NODE_CLASS], self._layouts[K.POSE_MASK], self._models)
            self._bank_probs = (lm_prob, -torch.expm1(torch.log1p(-lm_prob).sum(-1)))
        self._episodes = torch.zeros(batch_size, dtype=torch.long, device=self.device)
        self._id_table = torch.tensor(self.env_ids, dtype=torch.long, device=self.device)
        self._row_bank = torch.zeros(batch_size, dtype=torch.long, device=self.device)
        self._state: TensorDict | None = None
        self._make_spec()
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    def _make_spec(self):
        B, N, E, C = self.batch_size[0], self._num_nodes, self._num_edges, len(self.ontology.classes)
        mask = lambda: Binary(n=N, shape=(B, N), dtype=torch.bool, device=self.device)  # noqa: E731
        obs = {
            K.NODE_CLASS: Bounded(0, C - 1, shape=(B, N), dtype=torch.long, device=self.device),
            K.NODE_MASK: mask(),
            K.POSE_MASK: mask(),
            K.EDGE_INDEX: Bounded(0, N - 1, shape=(B, 2, E), dtype=torch.long, device=self.device),
            K.EDGE_MASK: Binary(n=E, shape=(B, E), dtype=torch.bool, device=self.device),
            K.TARGET: Bounded(0, C - 1, shape=(B,), dtype=torch.long, device=self.device),
            K.ACTION_MASK: mask(),
            K.STEP_COUNT: Bounded(0, self.budget, shape=(B, 1), dtype=torch.long, device=self.device),
        }
        if self.privileged:
            for key in K.PRIVILEGED_KEYS:
                obs[key] = Bounded(0.0, 1.0, shape=(B, N), dtype=torch.float32, device=self.device)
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

    def _set_seed(self, seed: int | None):
        self._rng = torch.Generator(device=self.device)
        self._rng.manual_seed(int(seed) if seed is not None else torch.seed())

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.batch_size[0]
        rows = None
        if tensordict is not None and "_reset" in tensordict.keys():
            rows = tensordict.get("_reset").reshape(B)
        if self._state is None or rows is None:
            rows = torch.ones(B, dtype=torch.bool, device=self.device)
        idx = rows.nonzero().squeeze(-1)
        bank = (idx + self._episodes[idx] * B) % len(self.env_ids)
        self._episodes = self._episodes + rows
        self._row_bank = self._row_bank.index_put((idx,), bank)
        if self.fresh_layouts:
            layouts = generate_layouts(len(idx), self.world, self.ontology, self._rng).select(*_LAYOUT_KEYS)
            layouts.update(landmark_edges(layouts, self._lm_capacity))
        else:
            layouts = self._layouts[bank]
        episode = self._spawn(layouts, self._models[bank], None if self.fresh_layouts else bank)
        if self._state is None:
            self._state = episode
        else:  # out of place: tensors handed out in earlier observations stay intact
            self._state = self._state.clone(False)
            for key, value in episode.items():
                self._state.set(key, self._state.get(key).index_put((idx,), value))
        return self._observation(self._state, torch.zeros(B, 1, dtype=torch.bool, device=self.device))

    def _spawn(self, layouts: TensorDict, models: torch.Tensor, bank: torch.Tensor | None = None) -> TensorDict:
        """Spawns the episode's target objects on ``layouts`` by the hidden ``models``.

        Every landmark spawns every allowed target independently; the episode's target
        is uniform among the classes with at least one instance. Only the chosen
        class's objects matter, so this samples the same joint law in three cheaper
        steps: which classes are present (``P(present) = 1 - prod(1 - P)``), the
        target among them, then its objects conditioned on at least one instance.
        """
        n, N = layouts.batch_size[0], self._num_nodes
        ar = torch.arange(n, device=self.device)
        if bank is None:  # fresh generator maps: landmarks live in slots [P, N)
            P = self.world.num_poses
            lm_prob = self._landmark_probs(layouts[K.NODE_CLASS][:, P:], layouts[K.POSE_MASK][:, P:], models)  # [n, T, L]
            p_present = -torch.expm1(torch.log1p(-lm_prob).sum(-1))  # [n, T]
        else:  # fixed layouts: both precomputed per environment id
            lm_prob, p_present = self._bank_probs
            p_present = p_present[bank]
        present = self._draw_until_any(p_present, "target class")
        choice = torch.rand(present.shape, generator=self._rng, device=self.device).masked_fill_(~present, -1).argmax(-1)
        if bank is None:
            prob = torch.nn.functional.pad(lm_prob[ar, choice], (P, 0))  # [n, N]
        else:
            prob = lm_prob[bank, choice]
        spawned = self._draw_until_any(prob, "target object")
        state = layouts.clone(False)
        state.update(
            {
                K.TARGET: self._target_ids[choice],
                "found": poses_seeing(layouts, spawned),
                "visited": torch.zeros(n, N, dtype=torch.bool, device=self.device),
                K.STEP_COUNT: torch.zeros(n, 1, dtype=torch.long, device=self.device),
            }
        )
        if self.privileged:
            state["landmark_prob"] = prob
            state["checked"] = torch.zeros(n, N, dtype=torch.bool, device=self.device)
        return state

    def _landmark_probs(self, node_class: torch.Tensor, pose_mask: torch.Tensor, models: torch.Tensor) -> torch.Tensor:
        """``[n, T, N]``: ``P(target t | class of node)`` on landmark nodes, 0 elsewhere."""
        cls = torch.where(pose_mask, 0, node_class)  # class 0 never holds a target
        T = len(self._target_ids)
        return models[:, self._target_ids].gather(2, cls[:, None].expand(-1, T, -1))

    def _draw_until_any(self, prob: torch.Tensor, what: str) -> torch.Tensor:
        """Bernoulli draws of ``prob [n, K]`` conditioned on at least one success per row."""
        if not (prob > 0).any(-1).all():
            raise KeysRLError(
                f"some maps cannot hold any {self.target_set} {what}: none of their furniture appears in the "
                "ontology's spawn rules. Use more landmarks (env.world.landmarks_min) or another ontology."
            )
        out = torch.rand(prob.shape, generator=self._rng, device=self.device) < prob
        redo = ~out.any(-1)
        while redo.any():  # rejection sampling on the rows with no success
            rows = redo.nonzero().squeeze(-1)
            out[rows] = torch.rand((len(rows), prob.shape[1]), generator=self._rng, device=self.device) < prob[rows]
            redo = ~out.any(-1)
        return out

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        s = self._state
        action = tensordict.get(K.ACTION).reshape(-1, 1)
        if self.validate_actions:
            allowed = self._action_mask(s).gather(1, action)
            if not allowed.all():
                bad = (~allowed.squeeze(1)).nonzero().squeeze(-1)[:5].tolist()
                raise KeysRLError(
                    f"actions {action.squeeze(1)[bad].tolist()} in batch rows {bad} are masked out by "
                    "'action_mask' (landmark or already visited pose). Sample actions with the mask, "
                    "e.g. MaskedCategorical(logits, mask=td['action_mask'])."
                )
        s = s.clone(False)
        hit = s["found"].gather(1, action)
        s["visited"] = s["visited"].scatter(1, action, True)
        s[K.STEP_COUNT] = s[K.STEP_COUNT] + 1
        if self.privileged:  # landmarks seen from the chosen pose are now known to be empty
            seen = (s["lm_dst"] == action) & s["lm_edge_mask"]
            s["checked"] = s["checked"].scatter_reduce(1, s["lm_src"], seen, "amax")
        self._state = s
        exhausted = ~(s[K.POSE_MASK] & ~s["visited"]).any(-1, keepdim=True)
        truncated = ~hit & ((s[K.STEP_COUNT] >= self.budget) | exhausted)
        out = self._observation(s, hit | truncated, hit, truncated)
        out.set(K.REWARD, hit.float())
        return out

    # ------------------------------------------------------------ observation
    def _action_mask(self, s: TensorDict) -> torch.Tensor:
        mask = s[K.POSE_MASK] & ~s["visited"] if self.mask_visited else s[K.POSE_MASK]
        return torch.where(mask.any(-1, keepdim=True), mask, s[K.POSE_MASK])

    def _observation(self, s, done, terminated=None, truncated=None) -> TensorDict:
        terminated = done if terminated is None else terminated
        truncated = done if truncated is None else truncated
        out = s.select(*_LAYOUT_KEYS, K.TARGET, K.STEP_COUNT)
        out.update({K.ACTION_MASK: self._action_mask(s), K.DONE: done, K.TERMINATED: terminated, K.TRUNCATED: truncated})
        if self.privileged:
            out.update(self._oracle_scores(s))
        return out

    def _oracle_scores(self, s: TensorDict) -> dict:
        """Exact posterior per pose (landmarks seen from visited poses are known empty) and the paper's max."""
        src, dst = s["lm_src"], s["lm_dst"]
        p = s["landmark_prob"].gather(1, src) * s["lm_edge_mask"]
        open_ = ~s["checked"].gather(1, src)
        log_miss = torch.zeros_like(s["landmark_prob"]).scatter_add(1, dst, torch.log1p(-p * open_))
        best = torch.zeros_like(s["landmark_prob"]).scatter_reduce(1, dst, p, "amax")
        pose = s[K.POSE_MASK]
        return {K.ORACLE_PROB: torch.where(pose, -torch.expm1(log_miss), 0.0), K.ORACLE_PAPER: torch.where(pose, best, 0.0)}

    # ------------------------------------------------------------- utilities
    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """A uniformly random allowed action (respects ``action_mask``)."""
        if tensordict is None or K.ACTION_MASK not in tensordict.keys():
            mask = self._action_mask(self._state) if self._state is not None else None
        else:
            mask = tensordict.get(K.ACTION_MASK)
        if mask is None:
            return super().rand_action(tensordict)
        action = torch.rand(mask.shape, device=mask.device).masked_fill_(~mask, -1.0).argmax(-1)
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


def make_env(env_cfg, env_set: str = "train", *, batch_size: int | None = None, seed: int = 0,
             device="cpu", privileged: bool = False, fresh_layouts: bool | None = None) -> SemanticMapEnv:
    """Builds the env of an ``env`` config node (``conf/env/*.yaml``) for one evaluation set.

    Args:
        env_cfg: mapping with ``id``, ``batch_size``, ``budget``, ``mask_visited``,
            ``fresh_layouts``, ``ontology``, ``unseen_ids``, ``world``.
        env_set: ``"train"``, ``"unseen_env"`` or ``"unseen_classes"`` (:data:`ENV_SETS`).
        batch_size, fresh_layouts: override the config's values.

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
    )
