"""The specs of :class:`~keys_rl.envs.SemanticMapEnv` in TorchRL's terms, and its compact observations.

The action spec is a ``Categorical(N, shape=(B,))`` that carries the current ``action_mask``
(:meth:`Categorical.update_mask <torchrl.data.Categorical.update_mask>`, at every reset and step),
so TorchRL's own ``env.rand_action()``, ``check_env_specs`` and ``ActionMask`` draw allowed nodes. It is a
:class:`NodeActionSpec`: its draws come from a generator of the env's own (seeded by the env's seed), with
:func:`keys_rl.masks.uniform_choice`, not from torch's global generator.

Compact observations (``SemanticMapEnv(compact=True)``) hold a ``map_id [B]`` (the row of the env's
layout bank, :attr:`SemanticMapEnv.map_bank <keys_rl.envs.SemanticMapEnv.map_bank>`) instead of the
static padded map: a replay buffer then stores indices, not maps. :class:`MapBank` puts the map
entries back before a policy reads them.

Example:
    >>> import torch
    >>> from keys_rl import SemanticMapEnv
    >>> world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
    >>> env = SemanticMapEnv(batch_size=2, env_id=[0, 1], world=world, compact=True)
    >>> td = env.reset()
    >>> "edge_index" in td.keys(), td["map_id"].tolist()
    (False, [0, 1])
    >>> full = MapBank(env.map_bank)(td)
    >>> full["edge_index"].shape[:2], bool((full["node_class"] == env.map_bank["node_class"]).all())
    (torch.Size([2, 2]), True)
"""

from __future__ import annotations

import warnings
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded
from torchrl.data import utils as _torchrl_data_utils
from torchrl.envs import ActionMask
from torchrl.envs.batched_envs import BatchedEnvBase

from keys_rl import keys as K
from keys_rl.envs.checks import LAYOUT_KEYS
from keys_rl.errors import KeysRLError
from keys_rl.masks import uniform_choice

__all__ = ["BANK_DIR", "IdenticalWorkersWarning", "MapBank", "NodeActionSpec", "PartialResetActionMask", "env_specs"]

_SEED_MIX = 0x9E3779B97F4A7C15  # chains the workers' seeds into the seed of a batched env's random actions
#: the folder :meth:`MapBank.dump` writes the bank into (inside a replay buffer's ``dumps`` folder)
BANK_DIR = "map_bank"


class NodeActionSpec(Categorical):
    """TorchRL's ``Categorical`` over nodes, drawing with a ``torch.Generator`` of its own and shared by its clones.

    :meth:`rand` draws a uniformly random allowed value per row of the mask (:meth:`update_mask
    <torchrl.data.Categorical.update_mask>`) with :func:`keys_rl.masks.uniform_choice` (one uniform number per
    row) and ``generator``; :meth:`project <torchrl.data.TensorSpec.project>` replaces values outside the mask
    the same way. ``generator=None`` draws from torch's global generator. Everything else is TorchRL's
    ``Categorical`` (``is_in``, ``==``, which operations keep the mask).

    The spec stands for the env's *current* choice set. Its clones share it: ``clone()`` (what
    ``RandomPolicy``, ``Collector(env, None)`` and ``TransformedEnv`` take) follows every later
    ``update_mask`` of the original or of another clone, and draws from the same generator, so a
    ``RandomPolicy`` of the env draws allowed nodes from the env's generator. Indexing, ``expand`` and
    reshapes keep the generator and take the mask as TorchRL does (a batched env's ``expand``-ed spec
    starts without one); pickling (``ParallelEnv``) copies the generator with its state; :meth:`to` another
    device gives a generator there, seeded from this one. ``NodeActionSpec(n, shape, mask=spec.mask.clone())``
    is a frozen copy.

    TorchRL's value-based modules take it as a ``Categorical`` (``QValueActor(..., spec=env.action_spec)``,
    ``DQNLoss(..., action_space=env.action_spec)``, ``DiscreteSACLoss``, ``EGreedyModule``, ``RandomPolicy``):
    importing :mod:`keys_rl` registers the class in TorchRL's table of action spaces.

    Args:
        n, shape, device, dtype, mask: as TorchRL's ``Categorical``.
        generator: where random values come from (on ``device``).

    Example:
        >>> spec = NodeActionSpec(4, shape=(2,), generator=torch.Generator().manual_seed(0))
        >>> copy = spec.clone()
        >>> spec.update_mask(torch.tensor([[False, True, False, True], [True, False, False, False]]))
        >>> a = copy.rand()
        >>> bool(spec.is_in(a)), a[1].item(), copy.generator is spec.generator
        (True, 0, True)
    """

    def __init__(self, n: int, shape=None, device=None, dtype=torch.long, mask=None,
                 generator: torch.Generator | None = None):
        self._current = [None]  # the mask, in a cell clones share (Categorical.__init__ sets it)
        super().__init__(n, shape, device, dtype, mask)
        self.generator = generator

    @property
    def mask(self) -> torch.Tensor | None:
        return self._current[0]

    @mask.setter
    def mask(self, value: torch.Tensor | None):
        self._current[0] = value

    def rand(self, shape: torch.Size | None = None) -> torch.Tensor:
        shape = torch.Size(() if shape is None else shape)
        if self.mask is None:
            return torch.randint(0, self.n, (*shape, *self.shape), generator=self.generator, device=self.device,
                                 dtype=self.dtype)
        return self._choice(self.mask.expand(*shape, *self.mask.shape))

    def _choice(self, mask: torch.Tensor) -> torch.Tensor:
        out = uniform_choice(mask, self.generator)
        if not bool(mask.gather(-1, out.unsqueeze(-1)).all()):  # (a row without candidates gives 0)
            raise KeysRLError("NodeActionSpec: a row of the action mask allows no action; an env's action_mask "
                              "must allow at least one node per row (update_mask with the current mask).")
        return out.to(self.dtype)

    def _project(self, val: torch.Tensor) -> torch.Tensor:
        if self.mask is None:
            return super()._project(val)
        mask = self.mask.expand(*torch.broadcast_shapes(self.mask.shape[:-1], val.shape), self.mask.shape[-1])
        out = ~mask.gather(-1, val.long().unsqueeze(-1)).squeeze(-1)
        return val.masked_scatter(out, self._choice(mask[out]).to(val.dtype)) if bool(out.any()) else val

    def _carry(self, spec):
        """``spec`` (a spec made from this one by TorchRL's code), drawing from this one's generator."""
        if isinstance(spec, tuple):
            return tuple(self._carry(s) for s in spec)
        spec.generator = self.generator
        return spec

    def clone(self) -> NodeActionSpec:
        out = self._carry(super().clone())
        out._current = self._current
        return out

    def __getitem__(self, idx) -> NodeActionSpec:
        return self._carry(super().__getitem__(idx))

    def expand(self, *shape) -> NodeActionSpec:
        return self._carry(super().expand(*shape))

    def _reshape(self, shape) -> NodeActionSpec:
        return self._carry(super()._reshape(shape))

    def _unflatten(self, dim, sizes) -> NodeActionSpec:
        return self._carry(super()._unflatten(dim, sizes))

    def squeeze(self, dim=None) -> NodeActionSpec:
        return self._carry(super().squeeze(dim))

    def unsqueeze(self, dim: int) -> NodeActionSpec:
        return self._carry(super().unsqueeze(dim))

    def unbind(self, dim: int = 0) -> tuple[NodeActionSpec, ...]:
        return self._carry(super().unbind(dim))

    def to(self, dest) -> NodeActionSpec:
        out = super().to(dest)
        if out is self:
            return self
        out.generator = self.generator
        if self.generator is not None and self.generator.device != out.device:  # a generator there
            out.generator = torch.Generator(device=out.device)
            out.generator.manual_seed(int(torch.randint(2**62, (), generator=self.generator)))
        return out


def _register_action_space(cls: type, name: str = "categorical") -> None:
    """Makes TorchRL's value-based modules recognise ``cls`` as the action space ``name``.

    ``QValueActor(spec=...)``, ``DQNLoss(action_space=...)``, ``DiscreteSACLoss(action_space=...)`` (and the other
    losses that take an ``action_space``) look the spec up by its exact class in TorchRL's table of action spaces
    (``torchrl.data.utils.ACTION_SPACE_MAP``), where a subclass of ``Categorical`` is missing: this adds it.
    """
    table = getattr(_torchrl_data_utils, "ACTION_SPACE_MAP", None)
    if isinstance(table, dict):
        table.setdefault(cls, name)


_register_action_space(NodeActionSpec)


def env_specs(B: int, N: int, E: int, C: int, *, budget: int, privileged_keys=(), track_path: bool = False,
              banked: int | None = None, device=None, generator: torch.Generator | None = None
              ) -> tuple[Composite, NodeActionSpec, Unbounded, Composite]:
    """``(observation, action, reward, done)`` specs of a ``B``-row env on maps of ``N`` nodes and ``E`` edge slots.

    Args:
        B, N, E: rows, node slots, edge slots; ``C``: classes ``node_class`` indexes.
        budget: goals per episode (``goal_count`` runs up to it).
        privileged_keys: the privileged observations written (:data:`keys_rl.keys.PRIVILEGED_KEYS`).
        track_path: add ``current_pose`` and ``distance``.
        banked: ``M`` for compact observations (a ``map_id`` into ``M`` maps instead of the map entries).
        device: of every spec.
        generator: of the action spec's random values (:class:`NodeActionSpec`).
    """
    mask = lambda: Binary(n=N, shape=(B, N), dtype=torch.bool, device=device)  # noqa: E731
    # ids are Categorical specs (values 0..n-1), not Bounded: TorchRL compares a Bounded spec's full low/high tensors
    obs = {} if banked is not None else {
        K.NODE_CLASS: Categorical(C, shape=(B, N), dtype=torch.long, device=device),
        K.NODE_MASK: mask(),
        K.POSE_MASK: mask(),
        K.EDGE_INDEX: Categorical(N, shape=(B, 2, E), dtype=torch.long, device=device),
        K.EDGE_MASK: Binary(n=E, shape=(B, E), dtype=torch.bool, device=device),
    }
    # which map a row shows: an index into the M banked maps, else an id that only says which rows share a map
    obs[K.MAP_ID] = (Categorical(banked, shape=(B,), dtype=torch.long, device=device) if banked is not None
                     else Unbounded(shape=(B,), dtype=torch.long, device=device))
    obs.update({
        K.TARGET: Categorical(C, shape=(B,), dtype=torch.long, device=device),
        K.ACTION_MASK: mask(),
        K.GOAL_COUNT: Categorical(budget + 1, shape=(B, 1), dtype=torch.long, device=device),
    })
    for key in privileged_keys:
        obs[key] = Bounded(0.0, 1.0, shape=(B, N), dtype=torch.float32, device=device)
    if track_path:
        obs[K.CURRENT_POSE] = Bounded(-1, N - 1, shape=(B,), dtype=torch.long, device=device)
        obs[K.DISTANCE] = Unbounded(shape=(B, 1), dtype=torch.float32, device=device)
    done = lambda: Categorical(2, shape=(B, 1), dtype=torch.bool, device=device)  # noqa: E731
    return (Composite(obs, shape=(B,), device=device),
            NodeActionSpec(N, shape=(B,), dtype=torch.long, device=device, generator=generator),
            Unbounded(shape=(B, 1), dtype=torch.float32, device=device),
            Composite({K.DONE: done(), K.TERMINATED: done(), K.TRUNCATED: done()}, shape=(B,), device=device))


class MapBank(TensorDictModuleBase):
    """Writes the map entries of compact observations: ``bank[map_id]`` for every :data:`LAYOUT_KEYS` entry.

    Put it before a policy that reads maps (``TensorDictSequential(MapBank(env.map_bank), actor,
    selected_out_keys=["action", "action_log_prob"])`` keeps the maps out of the collected frames) or apply
    it to a replay-buffer sample; the result equals the env's non-compact observations. A tensordict without
    ``map_id`` passes unchanged; a full observation of the env the bank came from (which holds ``map_id`` too)
    gets its own maps back, so one policy serves that env compact and full.
    The bank's tensors are buffers (``.to(device)`` moves them). A dumped replay buffer of compact frames
    needs its bank back: ``rb.dumps(path); MapBank(env.map_bank).dump(path)``, then ``rb.loads(path);
    bank = MapBank.load(path)``.

    Args:
        bank: ``[M]`` TensorDict of maps (:attr:`SemanticMapEnv.map_bank
            <keys_rl.envs.SemanticMapEnv.map_bank>`).
        map_key: the index entry (default ``map_id``); ``("next", "map_id")`` fills ``"next"``.

    Shapes:
        - ``map_id``: ``[*batch]`` int64, values in ``[0, M)``
        - out: each map entry ``[*batch, ...]`` (e.g. ``edge_index [*batch, 2, E]``)
    """

    def __init__(self, bank: TensorDictBase, map_key=K.MAP_ID):
        super().__init__()
        self._names = tuple(LAYOUT_KEYS)
        prefix = map_key[:-1] if isinstance(map_key, tuple) else ()
        self.out_keys = [(*prefix, key) if prefix else key for key in self._names]
        # the maps too (read, and kept, where there is no map_id): a selection of a policy's in_keys keeps them
        self.in_keys = [map_key, *self.out_keys]
        for i, key in enumerate(self._names):
            self.register_buffer(f"bank_{i}", bank.get(key).clone())

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        map_id = tensordict.get(self.in_keys[0], None)
        if map_id is None:  # no map id: nothing to fill
            return tensordict
        for i, out_key in enumerate(self.out_keys):
            tensordict.set(out_key, getattr(self, f"bank_{i}")[map_id])
        return tensordict

    @property
    def bank(self) -> TensorDict:
        """``[M]`` the maps, as given."""
        first = self.bank_0
        return TensorDict({k: getattr(self, f"bank_{i}") for i, k in enumerate(self._names)}, first.shape[:1])

    def dump(self, path) -> Path:
        """Writes the bank into the folder ``path`` (``<path>/map_bank``, beside a replay buffer's ``dumps(path)``)."""
        out = Path(path) / BANK_DIR
        self.bank.memmap(out, copy_existing=True, existsok=True)
        return out

    @classmethod
    def load(cls, path, map_key=K.MAP_ID) -> MapBank:
        """The bank :meth:`dump` wrote into the folder ``path``.

        Raises:
            KeysRLError: ``path`` holds no bank.
        """
        src = Path(path) / BANK_DIR
        if not src.is_dir():
            raise KeysRLError(f"no map bank in {str(path)!r} (no {BANK_DIR}/ folder): write it with "
                              "MapBank(env.map_bank).dump(path) when dumping the buffer, or rebuild it as "
                              "MapBank(SemanticMapEnv(..., compact=True).map_bank) with the env's ids and world")
        return cls(TensorDict.load_memmap(src).clone(), map_key)


class PartialResetActionMask(ActionMask):
    """TorchRL's ``ActionMask`` that also keeps the right mask across partial resets of batched envs.

    At a reset TorchRL's ``ActionMask`` copies the whole ``action_mask`` of the reset's raw output into the
    action spec, but at a partial reset (``"_reset"`` marks some rows) the rows that were not reset hold
    placeholders there: in a ``SerialEnv`` / ``ParallelEnv`` the workers that were not reset show their
    buffer's observation of *their* last reset, and the other rows of a reset worker zeros (TorchRL's
    ``EnvBase.reset`` pads what the reset did not write). Its next random action then takes a visited pose
    or finds an all-False row. This transform keeps the spec's mask (the one of the last step, which
    ``ActionMask`` set) in the rows ``"_reset"`` leaves alone (``docs/env.md``, "TorchRL's stock parts").

    Seeds. At a full reset it asks the workers for their seeds (:meth:`SemanticMapEnv.episode_seed
    <keys_rl.envs.SemanticMapEnv.episode_seed>`): workers of one seed play identical episodes, which it warns of
    (:class:`IdenticalWorkersWarning`: a ``SerialEnv`` / ``ParallelEnv`` of one factory without ``set_seed``); and
    after a ``set_seed`` of the batched env it reseeds the batched spec's generator from the workers' seeds, so
    the batched env's random actions follow ``set_seed`` too.

    Args:
        action_key, mask_key: as ``ActionMask``.

    Example:
        >>> from torchrl.envs import SerialEnv, TransformedEnv
        >>> from keys_rl import SemanticMapEnv
        >>> world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
        >>> env = TransformedEnv(SerialEnv(2, lambda: SemanticMapEnv(batch_size=2, world=world)),
        ...                      PartialResetActionMask())
        >>> td = env.rollout(30, break_when_any_done=False)  # several partial resets
        >>> bool(td["action_mask"].gather(-1, td["action"][..., None]).all())
        True
    """

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        spec = self.action_spec
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if reset is None or spec.mask is None:  # a full reset (or the first one): every row is new
            self._follow_seeds(spec)
            return self._call(tensordict_reset)
        mask = tensordict_reset.get(self.in_keys[1]).to(spec.device)
        spec.update_mask(torch.where(reset.reshape(*mask.shape[:-1], 1).to(spec.device), mask, spec.mask))
        return tensordict_reset

    def _follow_seeds(self, spec) -> None:
        """At a full reset of a batched env: warns when workers share a seed, and reseeds ``spec``'s generator from
        the workers' seeds when one was (re)seeded since the last full reset (random actions follow ``set_seed``)."""
        base = getattr(self.parent, "base_env", None) if self.parent is not None else None
        if not isinstance(base, BatchedEnvBase) or getattr(spec, "generator", None) is None:
            return
        try:
            seeds = [tuple(s) for s in base.episode_seed()]
        except (AttributeError, TypeError):  # workers other than SemanticMapEnv
            return
        if seeds == getattr(self, "_worker_seeds", None):
            return
        self._worker_seeds = seeds
        if len({seed for seed, _ in seeds}) < len(seeds):
            warnings.warn(f"the {len(seeds)} workers of this {type(base).__name__} have seeds {[s for s, _ in seeds]}"
                          ": workers of one seed play identical episodes. Call set_seed(<int>) on the batched env "
                          "(worker k gets a seed of its own) or give each factory its own seed.", IdenticalWorkersWarning,
                          stacklevel=2)
        mixed = 0
        for seed, _ in seeds:
            mixed = (mixed * _SEED_MIX + seed + 1) % (2**63 - 1)
        spec.generator.manual_seed(mixed)


class IdenticalWorkersWarning(UserWarning):
    """Workers of a batched env (``SerialEnv``, ``ParallelEnv``) have equal seeds, so they play identical episodes."""
