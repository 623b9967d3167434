"""keys_rl.report."""

from keys_rl.report.core import ENV_SET_TITLES, POLICY_ORDER, Run, Sweep, collect, expected_jobs, find_runs, main, pool, pooled_summary, run_status, unseen_class_similarity, write_report

__all__ = ['ENV_SET_TITLES', 'POLICY_ORDER', 'Run', 'Sweep', 'collect', 'expected_jobs', 'find_runs', 'main', 'pool', 'pooled_summary', 'run_status', 'unseen_class_similarity', 'write_report']
