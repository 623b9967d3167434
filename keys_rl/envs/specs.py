"""The specs of :class:`~keys_rl.envs.SemanticMapEnv` in TorchRL's terms, and its compact observations.

The action spec is a ``Categorical(N, shape=(B,))`` that carries the current ``action_mask``
(:meth:`Categorical.update_mask <torchrl.data.Categorical.update_mask>`, at every reset and step),
so TorchRL's own ``env.rand_action()``, ``check_env_specs`` and ``ActionMask`` draw allowed nodes.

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

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Binary, Bounded, Categorical, Composite, Unbounded

from keys_rl import keys as K
from keys_rl.envs.checks import LAYOUT_KEYS

__all__ = ["MapBank", "env_specs"]


def env_specs(B: int, N: int, E: int, C: int, *, budget: int, privileged_keys=(), track_path: bool = False,
              banked: int | None = None, device=None) -> tuple[Composite, Categorical, Unbounded, Composite]:
    """``(observation, action, reward, done)`` specs of a ``B``-row env on maps of ``N`` nodes and ``E`` edge slots.

    Args:
        B, N, E: rows, node slots, edge slots; ``C``: classes ``node_class`` indexes.
        budget: goals per episode (``goal_count`` runs up to it).
        privileged_keys: the privileged observations written (:data:`keys_rl.keys.PRIVILEGED_KEYS`).
        track_path: add ``current_pose`` and ``distance``.
        banked: ``M`` for compact observations (a ``map_id`` into ``M`` maps instead of the map entries).
        device: of every spec.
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
    if banked is not None:
        obs[K.MAP_ID] = Categorical(banked, shape=(B,), dtype=torch.long, device=device)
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
            Categorical(N, shape=(B,), dtype=torch.long, device=device),
            Unbounded(shape=(B, 1), dtype=torch.float32, device=device),
            Composite({K.DONE: done(), K.TERMINATED: done(), K.TRUNCATED: done()}, shape=(B,), device=device))


class MapBank(TensorDictModuleBase):
    """Writes the map entries of compact observations: ``bank[map_id]`` for every :data:`LAYOUT_KEYS` entry.

    Put it before a policy that reads maps (``TensorDictSequential(MapBank(env.map_bank), actor,
    selected_out_keys=["action", "action_log_prob"])`` keeps the maps out of the collected frames) or apply
    it to a replay-buffer sample; the result equals the env's non-compact observations.
    The bank's tensors are buffers (``.to(device)`` moves them).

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
        self.in_keys = [map_key]
        self.out_keys = [(*prefix, key) if prefix else key for key in self._names]
        for i, key in enumerate(self._names):
            self.register_buffer(f"bank_{i}", bank.get(key).clone())

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        map_id = tensordict.get(self.in_keys[0])
        for i, out_key in enumerate(self.out_keys):
            tensordict.set(out_key, getattr(self, f"bank_{i}")[map_id])
        return tensordict
