"""User-facing errors: each says what is wrong, the offending value, and how to fix it."""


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
