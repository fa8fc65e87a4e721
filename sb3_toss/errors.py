"""The error a user's mistake raises."""


class UsageError(ValueError):
    """Bad input from the user (an argument, a setting, a file): the CLI reports it as one
    line and exit code 2. A ``ValueError``, so library callers may catch either; any other
    exception is a bug and keeps its traceback."""
