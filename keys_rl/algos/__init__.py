"""keys_rl.algos: the actor-critic algorithms of ``python -m keys_rl.train algo=ppo|a2c`` (TorchRL's stock losses)."""

from keys_rl.algos.actor_critic import (ACTOR_CRITIC, EpisodeTracker, build_objective, load_critic, save_critic,
                                        train_actor_critic)

__all__ = ["ACTOR_CRITIC", "EpisodeTracker", "build_objective", "load_critic", "save_critic", "train_actor_critic"]
