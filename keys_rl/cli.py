"""Shared plumbing of the command-line entry points.

User errors (:class:`~keys_rl.errors.KeysRLError`: a bad config value, a missing file)
are printed as one paragraph on stderr and end the process with exit status 2, without
a traceback; every other exception is a bug and keeps its traceback.

Example:
    >>> import hydra
    >>> from keys_rl.cli import run_cli
    >>> @hydra.main(version_base=None, config_path="../conf", config_name="evaluate")
    ... @run_cli
    ... def main(cfg):
    ...     ...
"""

from __future__ import annotations

import functools
import sys
import textwrap

from keys_rl.errors import KeysRLError

#: exit status of a run stopped by a user error
USER_ERROR_EXIT = 2


def format_user_error(err: BaseException) -> str:
    """One paragraph: ``error: <message>``, whitespace collapsed, wrapped at 100 columns."""
    text = " ".join(str(err).split())
    return textwrap.fill(f"error: {text}", width=100)


def run_cli(main_fn):
    """Decorates a CLI body so that a :class:`KeysRLError` exits 2 with a one-paragraph message.

    Put it *under* ``@hydra.main`` (so it runs inside Hydra's job and Hydra never sees the
    exception). The wrapped function keeps its name, docstring and return value.
    """

    @functools.wraps(main_fn)
    def wrapper(*args, **kwargs):
        try:
            return main_fn(*args, **kwargs)
        except KeysRLError as err:
            sys.stdout.flush()
            print(format_user_error(err), file=sys.stderr, flush=True)
            sys.exit(USER_ERROR_EXIT)

    return wrapper
