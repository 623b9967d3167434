"""Shared plumbing of the command-line entry points.

User errors (:class:`~keys_rl.errors.KeysRLError`: a bad config value, a missing file)
are printed as one paragraph on stderr and end the process with exit status 2, without
a traceback; every other exception is a bug and keeps its traceback.

Inside a Hydra **multirun** job the wrapper never exits the process: ``sys.exit`` there
would stop the whole sweep (the basic launcher runs jobs in its own process, the joblib
launcher aborts every pending job when a worker raises ``SystemExit``). The job's error
is instead written to ``failed.json`` in its run directory (:data:`FAILED_FILE`: type,
message, traceback, overrides) and raised as a :class:`SweepJobError` (a plain, always
picklable exception: the joblib and submitit launchers send job results between
processes, and an exception that cannot be unpickled there aborts every job), which
Hydra records as a failed job while the other jobs go on; the sweep command still ends non-zero and
``python -m keys_rl.report`` lists the failed runs. A job that succeeds removes a
``failed.json`` left by an earlier attempt.

Example:
    >>> import hydra
    >>> from keys_rl.cli import run_cli
    >>> @hydra.main(version_base=None, config_path="../conf", config_name="evaluate")
    ... @run_cli
    ... def main(cfg):
    ...     ...
"""

from __future__ import annotations

import contextlib
import difflib
import errno
import functools
import json
import os
import sys
import textwrap
import time
import traceback
from pathlib import Path

from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import OverrideType
from hydra.types import RunMode
from omegaconf import OmegaConf

from keys_rl.store.atomic import atomic_write
from keys_rl.conf import CONF_DIR
from keys_rl.config_keys import MOVED
from keys_rl.errors import KeysRLError, file_error, printable, shorten

__all__ = ["FAILED_FILE", "SweepJobError", "USER_ERROR_EXIT", "check_overrides", "format_user_error", "run_cli",
           "write_failure"]


#: exit status of a run stopped by a user error
USER_ERROR_EXIT = 2
#: written into a Hydra job's run directory when the job raises
FAILED_FILE = "failed.json"


class SweepJobError(RuntimeError):
    """A multirun job failed; the message names the original error, ``failed.json`` has the rest."""


def _job_error(err: BaseException, run_dir: Path) -> SweepJobError:
    what = f"sys.exit({err.code!r})" if isinstance(err, SystemExit) else f"{type(err).__name__}: {' '.join(str(err).split())}"
    return SweepJobError(f"{what} (details: {run_dir / FAILED_FILE})")


def format_user_error(err: BaseException) -> str:
    """One paragraph: ``error: <message>``, whitespace collapsed, wrapped at 100 columns."""
    text = printable(" ".join(str(err).split()))
    return textwrap.fill(f"error: {text}", width=100, break_long_words=False, break_on_hyphens=False)  # paths whole


def _hydra_job():
    """``(run_dir, is_multirun, overrides)`` of the current Hydra job, or ``None`` outside Hydra."""
    try:
        if not HydraConfig.initialized():
            return None
        hc = HydraConfig.get()
        return Path(hc.runtime.output_dir), hc.mode == RunMode.MULTIRUN, list(hc.overrides.task)
    except Exception:  # noqa: BLE001 - no job config: behave like a plain CLI
        return None


def write_failure(run_dir, err: BaseException, overrides=None) -> Path:
    """Writes ``failed.json`` (error type, message, traceback, overrides) atomically into ``run_dir``."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    record = {
        "status": "failed",
        "user_error": isinstance(err, KeysRLError),
        "error_type": type(err).__name__,
        "message": " ".join(str(err).split()),
        "traceback": "".join(traceback.format_exception(type(err), err, err.__traceback__)),
        "overrides": list(overrides or []),
        "time": time.strftime("%Y-%m-%d %H:%M:%S"),
    }
    return atomic_write(run_dir / FAILED_FILE, lambda tmp: tmp.write_text(json.dumps(record, indent=2) + "\n"))


def _call(main_fn, args, kwargs):
    """``main_fn(*args, **kwargs)``; an ``OSError`` on a named file or folder becomes a :func:`~keys_rl.errors.file_error`."""
    try:
        return main_fn(*args, **kwargs)
    except OSError as err:
        if err.filename is None:  # not about a path the user gave: a bug or the machine, keep the traceback
            raise
        raise file_error(err) from err


def _record(job, err) -> None:
    """:func:`write_failure` into the job's run directory, unless that directory is what cannot be written."""
    try:
        write_failure(job[0], err, job[2])
    except OSError:
        pass


def run_cli(main_fn):
    """Decorates a CLI body so that a :class:`KeysRLError` exits 2 with a one-paragraph message.

    Put it *under* ``@hydra.main`` (so it runs inside Hydra's job and Hydra never sees the
    exception). The wrapped function keeps its name, docstring and return value. In a
    Hydra job, any failure also writes :data:`FAILED_FILE`; in a multirun job the error
    is re-raised as an ordinary exception instead of exiting (see the module docstring). An
    ``OSError`` that names a file or folder (unreadable, missing folder, read-only disk, a file
    where a folder should be) is a user error too: one line with the path and the fix.
    """

    @functools.wraps(main_fn)
    def wrapper(*args, **kwargs):
        job = _hydra_job()
        if job is not None:
            with contextlib.suppress(OSError):
                (job[0] / FAILED_FILE).unlink(missing_ok=True)
        try:
            result = _call(main_fn, args, kwargs)
        except KeysRLError as err:
            sys.stdout.flush()
            print(format_user_error(err), file=sys.stderr, flush=True)
            if job is not None:
                _record(job, err)
                if job[1]:
                    raise _job_error(err, job[0]) from None
            sys.exit(USER_ERROR_EXIT)
        except SystemExit as err:
            if job is None or err.code in (None, 0):
                raise
            _record(job, err)
            if job[1]:
                raise _job_error(err, job[0]) from None
            raise
        except Exception as err:
            if job is None:
                raise
            _record(job, err)
            if job[1]:
                raise _job_error(err, job[0]) from err
            raise
        return result

    return wrapper


def _flat_keys(node, prefix: str = "") -> list[str]:
    out = []
    for k, v in (node or {}).items():
        key = f"{prefix}{k}"
        out.append(key)
        if isinstance(v, dict):
            out.extend(_flat_keys(v, key + "."))
    return out


def _check_group_option(conf_dir: Path, group: str, option: str | None, prefix: str, searchpath: bool) -> None:
    """Exits 2 when ``<prefix><group>=<option>`` names a shared fragment of the group (``conf/<group>/_name.yaml``,
    pulled in by other options' ``defaults``, with ``???`` values of its own) or, unless options may also live on
    a user's ``hydra.searchpath``, no file at all; the message names the options that can be chosen, closest first.
    ``prefix``: the override's ``+``, shown back as the user typed it."""
    if not option:
        return
    exists = (conf_dir / group / f"{option}.yaml").is_file()
    shared = exists and option.startswith("_")
    if not shared and (exists or searchpath):
        return
    options = sorted(p.stem for p in (conf_dir / group).glob("*.yaml") if not p.stem.startswith("_"))
    choice, listed = f"{prefix}{group}={option}", f"{prefix}{group}={', '.join(options)}"
    if shared:
        text = (f"{choice} is not an option of its own: conf/{group}/{option}.yaml holds what other {group} options "
                f"share. Fix: choose one of {listed}.")
    else:
        close = difflib.get_close_matches(option, options, n=2, cutoff=0.6)
        hint = f"did you mean {' or '.join(f'{prefix}{group}={c}' for c in close)}? " if close else ""
        text = f"{choice} is not an option: there is no conf/{group}/{option}.yaml. Fix: {hint}the options are {listed}."
    print(format_user_error(KeysRLError(text)), file=sys.stderr, flush=True)
    sys.exit(USER_ERROR_EXIT)


#: config keys whose values are file or folder paths: taken as written (see :func:`quote_path_overrides`)
PATH_KEYS = ("eval.map", "policy", "run_dir", "pretrained", "eval.vectors", "eval.baseline_cache", "output",
             "hydra.run.dir", "hydra.sweep.dir")


def _hydra_quote(value: str) -> str:
    """``value`` as one quoted string of Hydra's override grammar."""
    if "'" not in value:
        return f"'{value}'"
    if '"' not in value:
        return f'"{value}"'
    return "'" + value.replace("'", "\\'") + "'"


def _hydra_reads(arg: str) -> bool:
    """Whether Hydra's override grammar can parse ``arg`` at all (as a value, a sweep, a list, ...)."""
    try:
        OverridesParser.create().parse_overrides([arg])
    except Exception:  # noqa: BLE001 - any grammar error
        return False
    return True


def quote_path_overrides(argv: list[str]) -> list[str]:
    """``argv`` with the path-valued overrides (:data:`PATH_KEYS`) quoted for Hydra where it would misread them.

    Hydra's override grammar reads ``,`` as a sweep, ``=`` and ``( )`` as syntax and refuses most
    non-ASCII letters, so ``eval.map=/data/my flat (ü), v2.json`` would not reach keys_rl as written.
    A path value that is not quoted already is quoted when Hydra cannot read it as one string, or when
    a file or folder of exactly that name exists (``a.json,b.json`` stays a sweep unless a file is
    named so).

    Example:
        >>> quote_path_overrides(["eval.map=/data/my flat (ü).json", "eval.episodes=5", "eval.map=a.json"])
        ["eval.map='/data/my flat (ü).json'", 'eval.episodes=5', 'eval.map=a.json']
    """
    out = []
    for arg in argv:
        key, sep, value = arg.partition("=")
        if sep and key in PATH_KEYS and value and value[0] not in "'\"" and (
                not _hydra_reads(arg) or Path(value).expanduser().exists()):
            arg = f"{key}={_hydra_quote(value)}"
        out.append(arg)
    return out


def _grammar_error(args: list[str]) -> str | None:
    """The message for the first override Hydra's grammar cannot read, with how to quote it; None if all parse."""
    for arg in args:
        try:
            OverridesParser.create().parse_overrides([arg])
        except Exception as err:  # noqa: BLE001 - Hydra's own grammar errors
            key, _, value = arg.partition("=")
            why = " ".join(str(err).split())
            return (f"the override {printable(arg)!r} is not valid in Hydra's override grammar ({shorten(why, 160)}). "
                    f"Fix: quote the value for Hydra inside the shell's quotes, e.g. "
                    f"\"{printable(key)}={printable(_hydra_quote(value))}\" (characters such as , = ( ) [ ] {{ }} "
                    "spaces and non-ASCII letters need it).")
    return None


def _dir_problem(path: Path) -> OSError | None:
    """Why the folder ``path`` cannot be created or written (an ``OSError`` naming it), or None; creates nothing."""
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        code = errno.EEXIST if p == path else errno.ENOTDIR
        return OSError(code, os.strerror(code), str(p))
    if not os.access(p, os.W_OK | os.X_OK):
        return PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(p))
    return None


def _check_run_dirs(config_name: str, conf_dir: Path, overrides: list[str], multirun: bool) -> None:
    """Exits 2 when the run directory (Hydra's, or ``run_dir``) cannot be made: a file in the way, no permission."""
    try:
        with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
            cfg = compose(config_name, overrides=overrides, return_hydra_config=True)
        found = {key: OmegaConf.select(cfg, key) for key in ("hydra.sweep.dir" if multirun else "hydra.run.dir", "run_dir")}
    except Exception:  # noqa: BLE001 - not ours to judge: Hydra reports it
        return
    for key, node in found.items():
        if isinstance(node, str) and node:
            err = _dir_problem(Path(node).expanduser())
            if err is not None:
                _exit_user_error(KeysRLError(f"{key}: {file_error(err)} (the run directory: {key}=<a folder you "
                                             "may write>)"))


def _exit_user_error(err: KeysRLError) -> None:
    print(format_user_error(err), file=sys.stderr, flush=True)
    sys.exit(USER_ERROR_EXIT)


def check_overrides(config_name: str, argv: list[str] | None = None, conf_dir: Path = CONF_DIR) -> None:
    """Exits 2 with a did-you-mean message when a command-line override names a config key that does not exist.

    Hydra refuses such an override too (``Key 'episods' is not in struct``) but names no
    close key. This check composes the config with the command line's group choices (the
    first value of a sweep), looks up every plain ``key=value`` override, and for an
    unknown one prints ``error: unknown config key train.episods. Fix: did you mean
    train.episodes? ...`` and exits :data:`USER_ERROR_EXIT`; so does a group choice of a shared fragment
    (``algo=_actor_critic``) or of an option that does not exist (``proxy=fast_transfr``: did you
    mean ``proxy=fast_transfer``?), with the group's real options. Anything it cannot judge (
    ``+key=`` additions, options on a ``hydra.searchpath``) is left to Hydra.

    Before that, path values are quoted where Hydra would misread them (:func:`quote_path_overrides`;
    with ``argv=None`` in ``sys.argv`` itself, for ``hydra.main``); an override Hydra's grammar cannot
    read exits 2 saying how to quote it; and a run directory that cannot be made (a file in its place,
    a read-only folder) exits 2 naming it, before Hydra tries.
    """
    if argv is None:
        sys.argv[1:] = quote_path_overrides(sys.argv[1:])
        argv = sys.argv[1:]
    else:
        argv = quote_path_overrides(argv)
    multirun = any(a in ("-m", "--multirun") for a in argv)
    args = [a for a in argv if not a.startswith("-") and "=" in a]
    if not args:
        return
    bad = _grammar_error(args)
    if bad:
        _exit_user_error(KeysRLError(bad))
    searchpath = any(a.startswith("hydra.searchpath") for a in args)  # group options may live elsewhere too
    try:
        parsed = OverridesParser.create().parse_overrides(args)
        choices, values, dirs = [], [], []
        for o in parsed:
            key = o.key_or_group
            if key in PATH_KEYS and key.endswith("dir") and o.type == OverrideType.CHANGE and not o.is_sweep_override():
                dirs.append(o.input_line)
            if key.startswith("hydra") or o.package:
                continue
            is_group = o.is_add() or o.is_delete() or (conf_dir / key).is_dir()
            first = next(iter(o.sweep_string_iterator())) if o.is_sweep_override() else o.get_value_element_as_str()
            if (conf_dir / key).is_dir() and not o.is_delete():  # a group choice (or several, in a sweep)
                for option in o.sweep_string_iterator() if o.is_sweep_override() else [first]:
                    _check_group_option(conf_dir, key, option, "+" if o.is_add() else "", searchpath)
            if is_group:
                choices.append(f"{'+' if o.is_add() else '~' if o.is_delete() else ''}{key}" + (
                    "" if o.is_delete() and o.value() is None else f"={first}"))
            elif o.type == OverrideType.CHANGE:
                values.append(key)
        with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
            cfg = compose(config_name, overrides=choices)
        known = _flat_keys(OmegaConf.to_container(cfg, resolve=False))
    except Exception:  # noqa: BLE001 - not ours to judge: Hydra reports it
        return
    _check_run_dirs(config_name, conf_dir, choices + dirs, multirun)
    for key in values:
        if key in known:
            continue
        close = difflib.get_close_matches(key, known, n=2, cutoff=0.8)
        parent = key.rsplit(".", 1)[0] if "." in key else ""
        siblings = [k for k in known if (k.rsplit(".", 1)[0] if "." in k else "") == parent]
        fix = (f"{key} is now {MOVED[key]}." if key in MOVED else f"did you mean {' or '.join(close)}?" if close
               else f"keys at this level: {', '.join(siblings[:12])}")
        print(format_user_error(KeysRLError(
            f"unknown config key {key!r} (in the {config_name}.yaml config with this command line). Fix: {fix} "
            f"(a new key would be added with +{key}=...)")), file=sys.stderr, flush=True)
        sys.exit(USER_ERROR_EXIT)
