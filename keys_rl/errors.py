"""User-facing errors: each says what is wrong, the offending value, and how to fix it."""

import errno


class KeysRLError(Exception):
    """Base class of errors caused by user input (configs, files, arguments).

    The command-line entry points print these as one paragraph, without a traceback.
    """


class ConfigError(KeysRLError, ValueError):
    """A configuration value is invalid.

    Args:
        field: dotted name of the field, e.g. ``"env.budget"``.
        value: the value received.
        expected: what would be valid.
        fix: an override or edit that fixes it (optional).
    """

    def __init__(self, field: str, value, expected: str, fix: str | None = None):
        msg = f"{field}={value!r} is invalid: expected {expected}."
        if fix:
            msg += f" Fix: {fix}"
        super().__init__(msg)
        self.field, self.value = field, value


def check_int(value, field: str, *, minimum: int = 1, expected: str | None = None, fix: str | None = None) -> int:
    """``value`` if it is an int (not a bool) of at least ``minimum``, else a :class:`ConfigError` naming ``field``.

    Example:
        >>> check_int(3, "env.budget")
        3
        >>> check_int(0, "env.budget", fix="the paper uses env.budget=10")
        Traceback (most recent call last):
        ...
        keys_rl.errors.ConfigError: env.budget=0 is invalid: expected a positive integer. Fix: the paper uses env.budget=10
    """
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        what = expected or ("a positive integer" if minimum == 1 else f"an integer >= {minimum}")
        raise ConfigError(field, value, what, fix)
    return value


#: the longest value a message shows before it is shortened (:func:`shorten`)
MESSAGE_VALUE_CHARS = 60


def shorten(text: str, limit: int = MESSAGE_VALUE_CHARS) -> str:
    """``text`` cut to at most ``limit`` characters, the middle replaced by ``...`` and the full length.

    Example:
        >>> shorten("x" * 200_000)
        'xxxxxxxxxxxxxxxxxxxxxxxxxx...(200000 characters)...xxxxxxxxx'
        >>> shorten("p07")
        'p07'
    """
    if len(text) <= limit:
        return text
    middle = f"...({len(text)} characters)..."
    head = max(1, (limit - len(middle)) * 3 // 4)
    tail = max(1, limit - len(middle) - head)
    return text[:head] + middle + text[-tail:]


def printable(text) -> str:
    """``str(text)`` safe to print on any terminal: control characters, lone surrogates and other unprintable
    characters as ``\\n``, ``\\ud800``-style escapes; printable text (any script) unchanged.

    Example:
        >>> printable("küche\\n2"), printable("p\\ud800")
        ('küche\\\\n2', 'p\\\\ud800')
    """
    text = str(text)
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _os_fix(err: OSError) -> str:
    return {
        errno.ENOENT: "check the path: the file or a folder on the way to it does not exist (create the folder first)",
        errno.EACCES: "choose a location you may read/write, or change its permissions",
        errno.EPERM: "choose a location you may read/write, or change its permissions",
        errno.EROFS: "the file system is read-only: choose a location on a writable disk",
        errno.EISDIR: "it is a folder: give the path of a file (inside it)",
        errno.ENOTDIR: "a part of the path is a file, not a folder: choose another path",
        errno.EEXIST: "a file of that name is in the way: remove it or choose another path",
        errno.ENOSPC: "the disk is full: free space or choose another disk",
        errno.ENAMETOOLONG: "shorten the path",
    }.get(err.errno, "check the path and its permissions")


def file_error(err: OSError) -> KeysRLError:
    """A :class:`KeysRLError` for an ``OSError`` on a file or folder: the path, the system's reason and the fix.

    Example:
        >>> print(file_error(PermissionError(13, "Permission denied", "/data/flat.json")))
        cannot use '/data/flat.json': Permission denied. Fix: choose a location you may read/write, or change its permissions.
    """
    path = printable(shorten(str(err.filename), 200))
    other = f" -> '{printable(shorten(str(err.filename2), 200))}'" if getattr(err, "filename2", None) else ""
    return KeysRLError(f"cannot use '{path}'{other}: {err.strerror or err}. Fix: {_os_fix(err)}.")
