r"""Aggregate a sweep of training runs into the paper's tables and figures.

``python -m keys_rl.report <sweep dir> [--out DIR]`` walks a Hydra multirun directory (for
example ``outputs/sweeps/paper_small`` of ``python -m keys_rl.train -m +experiment=paper_small``),
reads every run's ``metrics.json`` and ``.hydra/config.yaml``, and writes ``report.md`` with

* **Table 1**: success rate and steps to target on the training environment and on
  unseen environments for random / no pre-training / pre-training / target-blind /
  ``oracle`` / ``oracle_paper``;
* **Table 2**: the same on unseen environments with unseen target classes, and a table of
  every unseen class with its nearest training class (cosine similarity of the word vectors
  the policy reads) next to each policy's success on it;
* class-wise tables, the run inventory, and the list of **missing, failed and incomplete
  runs** (expected grid points from the sweep's ``multirun.yaml`` versus run directories
  found: nothing is silently dropped);

and PNG figures under ``figures/``: training curves (mean and 90% band over runs, one line
per variant), success bars and steps-to-target box plots, class-wise success and steps for
seen and unseen classes, and word-vector similarity versus unseen-class success.
The pieces, in the order the data flows: :mod:`~keys_rl.report.runs` (find the runs and
their states), :mod:`~keys_rl.report.stats` (pool their evaluation summaries),
:mod:`~keys_rl.report.tables` and :mod:`~keys_rl.report.figures` (draw them),
:mod:`~keys_rl.report.write` (``report.md`` and the command line); the policy columns'
order and titles are :mod:`~keys_rl.report.columns`.
"""

from keys_rl.report.columns import ENV_SET_TITLES, POLICY_ORDER
from keys_rl.report.runs import Run, Sweep, collect, expected_jobs, find_runs, run_status
from keys_rl.report.stats import pool, pooled_summary, unseen_class_similarity
from keys_rl.report.write import main, write_report

__all__ = ['ENV_SET_TITLES', 'POLICY_ORDER', 'Run', 'Sweep', 'collect', 'expected_jobs', 'find_runs', 'main', 'pool', 'pooled_summary', 'run_status', 'unseen_class_similarity', 'write_report']
