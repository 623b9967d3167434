"""keys_rl.algos: the actor-critic algorithms of ``python -m keys_rl.train algo=ppo|a2c`` (TorchRL's stock losses),
and the pieces of TorchRL's discrete value-based losses (DQN, discrete SAC) on the env."""

from keys_rl.algos.actor_critic import (ACTOR_CRITIC, EpisodeTracker, build_objective, load_critic, save_critic,
                                        train_actor_critic)
from keys_rl.algos.discrete import q_network, reachable_entropy

__all__ = ["ACTOR_CRITIC", "EpisodeTracker", "build_objective", "load_critic", "save_critic", "q_network", "reachable_entropy",
           "train_actor_critic"]
