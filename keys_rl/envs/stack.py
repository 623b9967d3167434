r"""Many independent agents in one process: a stacked env, a stacked network, per-agent RNG streams.

``python -m keys_rl.train agents=K`` trains ``K`` agents as one model. Agent ``k`` owns
rows ``[k B, (k+1) B)`` of every batch and has everything a single run of it would have:

* **its episodes**: :class:`AgentStackEnv` resets each agent's rows with that agent's own
  :class:`~keys_rl.envs.SemanticMapEnv` (its environment id, its seed, its generator), so
  the maps, targets and spawns are the ones a single run with that seed draws; building
  the episodes' states from those draws and every step, which draw no random numbers,
  run once for all ``K B`` rows;
* **its weights**: :class:`StackedPolicyNet` runs agent ``k``'s own
  :class:`~keys_rl.nn.GCNPolicyNet` on its rows (initialised from its own seed), so a
  row's logits and the gradients of agent ``k``'s weights are computed exactly as in the
  single run, on exactly the same tensors;
* **its actions**: :class:`~keys_rl.nn.WaveUniforms` draws the sampler's uniform numbers
  of agent ``k``'s rows from a generator holding the global RNG state its single run would
  have, a whole wave's at once (as the single run does), so the agents' streams do not
  depend on how long the other agents' episodes last;
* **its optimiser state**: Adam is element-wise, so one Adam over the stack is ``K``
  independent Adams (gradient-norm clipping, which is not, is applied per agent);
* **its loss**: :class:`~keys_rl.objectives.ReinforceLoss` with ``groups=K`` computes the
  baseline within each agent's rows and normalises each agent's objective by its own rows.

What the stack shares is the Python and TensorDict work of every reset (all but its random draws), step,
sampling call, loss and optimiser step: those run once per update instead of ``K`` times.
The result is that agent ``k`` of a stack ends with the weights of the single run
``seed = agent_seeds[k], env.id = agent_env_ids[k]`` (tested bit for bit on CPU in
``tests/test_agents.py``).

Example:
    >>> import torch
    >>> from keys_rl import SemanticMapEnv
    >>> from keys_rl.nn import GCNPolicyNet, StackedPolicyNet, WaveUniforms, make_actor
    >>> from keys_rl.world import class_vectors
    >>> world = {"num_poses": 40, "landmarks_min": 5, "landmarks_max": 15}
    >>> env = AgentStackEnv([SemanticMapEnv(batch_size=4, env_id=i, seed=i, world=world) for i in (0, 1)])
    >>> vectors = class_vectors(env.ontology.classes)
    >>> nets = [GCNPolicyNet(vectors) for _ in range(2)]
    >>> uniforms = WaveUniforms(env.budget, [torch.Generator().manual_seed(s) for s in (0, 1)], rows=4)
    >>> actor = make_actor(StackedPolicyNet(nets, rows=4), uniform=uniforms)
    >>> uniforms.new_wave()
    >>> env.rollout(10, actor, break_when_all_done=True)["action"].shape[0]
    8
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDictBase

from keys_rl import keys as K
from keys_rl.envs.semantic_map import SemanticMapEnv
from keys_rl.errors import ConfigError

__all__ = ["MAP_ID_STRIDE", "AgentStackEnv"]

#: the ``map_id`` range of each agent of a stack whose agents hold different maps (agent ``k``: ``k`` times this on)
MAP_ID_STRIDE = 2**40


class AgentStackEnv(SemanticMapEnv):
    """``K`` training envs as one batched env of ``K * B`` rows (agent ``k``: rows ``[kB, (k+1)B)``).

    Every reset is a full reset of all rows (a wave of fresh episodes, as
    :func:`keys_rl.train.train` collects them): each member env draws its rows' new
    episodes with its own generator, exactly as it would alone; the stack builds all
    rows' states from those draws at once, and then all rows step together.

    Args:
        members: ``K`` :class:`~keys_rl.envs.SemanticMapEnv` with the same batch size,
            budget, world and ontology (different ids and seeds are the point). Path
            features (``start_pose``, ``travel_cost``, ``track_path``) and privileged
            observations are not supported in a stack.
    """

    def __init__(self, members: Sequence[SemanticMapEnv]):
        members = list(members)
        if not members:
            raise ConfigError("agents", 0, "at least one agent")
        m0 = members[0]
        for k, m in enumerate(members):
            same = (m.batch_size == m0.batch_size and m.budget == m0.budget and m.world == m0.world
                    and m.ontology.classes == m0.ontology.classes and m.target_set == m0.target_set
                    and m.mask_visited == m0.mask_visited and m.fresh_layouts == m0.fresh_layouts
                    and m._num_nodes == m0._num_nodes and m._num_edges == m0._num_edges and m.device == m0.device)
            if not same:
                raise ConfigError(f"agents[{k}]", f"env {m.env_ids}", "the same batch size, budget, world, ontology "
                                  "and options as agent 0", "stack only agents that differ in env.id and seed")
            if m._paths or m.privileged:
                raise ConfigError(f"agents[{k}]", "path features or privileged observations",
                                  "a plain training env (no start_pose, travel_cost or track_path)",
                                  "train such agents one per process (agents=1)")
        B = m0.batch_size[0]
        super().__init__(batch_size=B * len(members), env_id=[i for m in members for i in m.env_ids],
                         targets=m0.target_set, fresh_layouts=m0.fresh_layouts, budget=m0.budget,
                         mask_visited=m0.mask_visited, world=m0.world, ontology=m0.ontology, device=m0.device,
                         validate_actions=m0.validate_actions)
        self.members = members
        self.rows_per_agent = B
        # every member shows one fixed layout: the stacked layouts are the same at every reset (built once, see
        # _stacked_layouts); members on the same one (one environment id) keep it as one broadcast view
        one = not m0.fresh_layouts and all(m._layouts.batch_size[0] == 1 for m in members)
        self._one_layout_each = one
        self._shared_map_keys = tuple(m0._layouts.keys(True, True)) if one and all(
            torch.equal(m._layouts.get(k), m0._layouts.get(k)) for m in members[1:] for k in m0._layouts.keys(True, True)
        ) else ()
        self._fixed_layouts: TensorDictBase | None = None

    def _set_seed(self, seed: int):
        super()._set_seed(seed)  # the stack's own generator is never drawn from (None is refused there)
        for k, m in enumerate(getattr(self, "members", ())):
            m.set_seed(int(seed) + k)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys() and self._state is not None:
            if not bool(tensordict.get("_reset").all()):
                raise NotImplementedError(
                    "AgentStackEnv resets all rows at once (waves of full episodes, as keys_rl.train collects "
                    "them); for partial resets (e.g. a Collector) use one SemanticMapEnv per agent.")
        # each member draws its rows' episodes with its own generator, exactly as alone; their states and the
        # observation are built once, for the stack
        parts = [m._new_episodes() for m in self.members]
        draws = [torch.cat(d) for d in zip(*(p[2] for p in parts))]
        self._state = self._episode_state(self._stacked_layouts([p[1] for p in parts]), *draws)
        return self._shown(self._observation(self._state, torch.zeros(self.batch_size[0], 1, dtype=torch.bool,
                                                                       device=self.device)))

    @property
    def current_env_ids(self) -> torch.Tensor:
        """``[K B]`` int64: the environment id of the episode each row plays now (agent ``k``'s rows: its member's)."""
        return torch.cat([m.current_env_ids for m in self.members])

    def _stacked_layouts(self, layouts: list[TensorDictBase]) -> TensorDictBase:
        """The members' layouts of a reset, one after the other (see :func:`_stack_states`).

        Members that each show one fixed layout show the same ones at every reset: those
        are stacked once and reused (the env never writes into a state's tensors). Members on
        different maps get disjoint ``map_id`` ranges (agent ``k``'s ids plus ``k`` times
        :data:`MAP_ID_STRIDE`), members on one map keep its id.
        """
        if self._fixed_layouts is not None:
            return self._fixed_layouts
        if not self._shared_map_keys:  # agent k's maps are its own: its map ids move past the others'
            layouts = [lay.set(K.MAP_ID, lay.get(K.MAP_ID) + k * MAP_ID_STRIDE) for k, lay in enumerate(layouts)]
        stacked = _stack_states(layouts, self._shared_map_keys)
        if self._one_layout_each:
            self._fixed_layouts = stacked
        return stacked

    def rng_state(self) -> list:
        """The members' generator states and episode counters (for training snapshots)."""
        return [(m._rng.get_state(), m._episodes.cpu()) for m in self.members]

    def set_rng_state(self, state: list) -> None:
        """Restores :meth:`rng_state`."""
        for m, (rng, episodes) in zip(self.members, state, strict=True):
            m._rng.set_state(rng)
            m._episodes = episodes.to(m._episodes.device)


def _stack_states(states: list[TensorDictBase], shared: Sequence = ()) -> TensorDictBase:
    """The members' states or layouts one after the other (``torch.cat``), the entries in ``shared`` as one view.

    Members on the same environment id hold the same fixed layout, each as broadcast views
    of its map (stride 0 along the batch). Concatenating them would copy that map ``K B``
    times (``edge_index`` alone: 30 MB for 10 agents of 64 rows) and hand the network
    copies it must compare again to find that they are one map, so the entries in
    ``shared`` (the map, found equal in every member when the stack was built) become a
    broadcast view of the first member's; every other entry is concatenated.
    """
    states = _pad_to_common_width(states)
    rows = sum(s.batch_size[0] for s in states)
    out = states[0].empty()
    out.batch_size = torch.Size([rows])
    for key in states[0].keys(True, True):
        if key in shared:
            v0 = states[0].get(key)
            out.set(key, v0[:1].expand(rows, *v0.shape[1:]))
        else:
            out.set(key, torch.cat([s.get(key) for s in states]))
    return out


def _pad_to_common_width(states: list[TensorDictBase]) -> list[TensorDictBase]:
    """Zero-pads entries whose last dimension differs between members (per-map landmark-edge lists)."""
    out = [s.clone(False) for s in states]
    for key in states[0].keys(True, True):
        widths = {s.get(key).shape for s in states}
        if len(widths) > 1:
            width = max(s.get(key).shape[-1] for s in states)
            for s in out:
                v = s.get(key)
                s.set(key, torch.nn.functional.pad(v, (0, width - v.shape[-1])), inplace=False)
    return out
