"""Evaluation: playing a policy on a set of episodes and summarising them (``python -m keys_rl.evaluate``).

:mod:`~keys_rl.evaluate.episodes` plays episodes and turns them into metrics;
:mod:`~keys_rl.evaluate.policy` evaluates an actor in memory with the CLI's protocol;
:mod:`~keys_rl.evaluate.run` builds the env sets, the policies and baselines of a config
and is the command line's body.
"""

from keys_rl.evaluate.episodes import (PATH_FIELDS, RESULT_FIELDS, extra_class_note, format_class_table, new_class_note,
                                       run_episodes, spl_terms, summarize)
from keys_rl.evaluate.policy import evaluate_policy
from keys_rl.evaluate.run import (baseline_spec, episode_cached, evaluate, evaluate_run, load_policy_checkpoint,
                                  needs_privileged, resolve_policy)

__all__ = ["PATH_FIELDS", "RESULT_FIELDS", "baseline_spec", "episode_cached", "evaluate", "evaluate_policy", "evaluate_run",
           "extra_class_note", "format_class_table", "load_policy_checkpoint", "needs_privileged", "new_class_note",
           "resolve_policy", "run_episodes", "spl_terms", "summarize"]
