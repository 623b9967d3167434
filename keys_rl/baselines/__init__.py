"""Baseline policies: random, the oracles (exact, paper, static, prior, target-blind) and the travel oracle.

:mod:`~keys_rl.baselines.greedy` is the greedy masked policy every oracle builds on,
:mod:`~keys_rl.baselines.policies` holds the baselines by name (:data:`BASELINES`),
:mod:`~keys_rl.baselines.paths` the oracle that also weighs the path to each pose.
"""

from keys_rl.baselines.greedy import GreedyMaskedPolicy, GreedyOnScore
from keys_rl.baselines.paths import TravelOraclePolicy, current_distances
from keys_rl.baselines.policies import (BASELINES, OracleBlindPolicy, OraclePaperPolicy, OraclePolicy,
                                        OraclePriorPolicy, OracleStaticPolicy, RandomPolicy, check_baseline_names,
                                        make_baseline)

__all__ = ["BASELINES", "GreedyMaskedPolicy", "GreedyOnScore", "OracleBlindPolicy", "OraclePaperPolicy", "OraclePolicy",
           "OraclePriorPolicy", "OracleStaticPolicy", "RandomPolicy", "TravelOraclePolicy", "check_baseline_names",
           "current_distances", "make_baseline"]
