"""Figures without ``pyplot``: what :mod:`keys_rl.train` and :mod:`keys_rl.report` draw with.

A :class:`matplotlib.figure.Figure` made directly renders to PNG with the Agg canvas, so the
library never switches the caller's matplotlib backend (``matplotlib.use``), keeps no figure
in ``pyplot``'s global registry (nothing to close) and does not import ``pyplot``, which
would add to the start-up of every job of a sweep.

Example:
    >>> import tempfile, pathlib
    >>> fig, ax = subplots(figsize=(3, 2))
    >>> _ = ax.plot([0, 1], [1, 0])
    >>> path = pathlib.Path(tempfile.mkdtemp()) / "line.png"
    >>> fig.savefig(path)
    >>> path.read_bytes()[:4] == b"\\x89PNG"
    True
"""

from __future__ import annotations

from matplotlib.figure import Figure

__all__ = ["subplots"]


def subplots(nrows: int = 1, ncols: int = 1, **kwargs):
    """``(figure, axes)`` as ``pyplot.subplots`` returns them; ``figsize``/``dpi`` go to the figure."""
    fig = Figure(**{k: kwargs.pop(k) for k in ("figsize", "dpi") if k in kwargs})
    return fig, fig.subplots(nrows, ncols, **kwargs)
