"""keys_rl: object-centric navigation policies on semantic graph maps, on TorchRL.

First public implementation of "Where are the Keys? Learning Object-Centric Navigation
Policies on Semantic Maps with Graph Convolutional Networks" (Suenderhauf, 2020).
"""

from keys_rl.envs import SemanticMapEnv
from keys_rl.world import Ontology, WorldConfig

__all__ = ["SemanticMapEnv", "Ontology", "WorldConfig"]
__version__ = "0.1.0"
