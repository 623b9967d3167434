"""Asking a policy where to look on a map file (``python -m keys_rl.query``).

:mod:`~keys_rl.query.rank` scores the poses of a map for a target, :mod:`~keys_rl.query.plot`
prints and draws a ranking.
"""

from keys_rl.query.plot import format_ranking, plot_file, plot_query
from keys_rl.query.rank import DEFAULT_CHECKPOINT, QueryResult, main, plausibility_of, query, rank

__all__ = ["DEFAULT_CHECKPOINT", "QueryResult", "format_ranking", "main", "plausibility_of", "plot_file", "plot_query",
           "query", "rank"]
