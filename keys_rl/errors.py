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
