"""Training (``python -m keys_rl.train``): :func:`~keys_rl.train.loop.train` reads as build / loop / finish.

:mod:`~keys_rl.train.loop` is the loop, :mod:`~keys_rl.train.builders` the loss and
schedule it builds, :mod:`~keys_rl.train.runs` the run directories and
:mod:`~keys_rl.curves` the curves and the summary printed at the end.
"""

from keys_rl.train.loop import train

__all__ = ["train"]
