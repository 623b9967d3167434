"""keys_rl.envs: the semantic-map world as a batched TorchRL environment.

:class:`SemanticMapEnv` (dynamics and specs) with the pieces it is built from: geometry on
the pose graph, path lengths, the partial-step fast path, argument checks, whole-episode rollouts (:func:`rollout_episodes`); building envs
from config (:func:`make_env`) and stacks of agents' envs (:class:`AgentStackEnv`); its specs in TorchRL's terms
(:class:`NodeActionSpec`, :class:`PartialResetActionMask` for batched envs, :class:`MapBank` for compact frames).
"""

from keys_rl.envs.geometry import (NearestTarget, chain_coordinates, landmark_edges, pose_distances, poses_seeing,
                                   shortest_path_to_any)
from keys_rl.envs.semantic_map import EPISODE_STATIC_KEYS, SemanticMapEnv
from keys_rl.envs.history import HISTORY_FEATURES, NUM_HISTORY_FEATURES, HistoryFeatures
from keys_rl.envs.make import ENV_SETS, held_out_ids, make_env
from keys_rl.envs.rollout import rollout_episodes
from keys_rl.envs.specs import IdenticalWorkersWarning, MapBank, NodeActionSpec, PartialResetActionMask
from keys_rl.envs.stack import AgentStackEnv

__all__ = ['AgentStackEnv', 'ENV_SETS', 'EPISODE_STATIC_KEYS', 'HISTORY_FEATURES', 'HistoryFeatures', 'IdenticalWorkersWarning', 'MapBank',
           'NUM_HISTORY_FEATURES', 'NearestTarget', 'NodeActionSpec', 'PartialResetActionMask', 'SemanticMapEnv',
           'chain_coordinates', 'held_out_ids', 'landmark_edges', 'make_env', 'pose_distances', 'poses_seeing',
           'rollout_episodes', 'shortest_path_to_any']
