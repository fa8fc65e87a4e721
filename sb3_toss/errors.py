"""The error a user's mistake raises."""


class UsageError(ValueError):
    """Bad input from the user (an argument, a setting, a file): the CLI reports it as one
    line and exit code 2. A ``ValueError``, so library callers may catch either; any other
    exception is a bug and keeps its traceback."""


def first_line(exc: BaseException) -> str:
    """An exception's message, first line only (its type's name if it has none)."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__
