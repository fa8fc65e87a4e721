"""``sb3-toss``: the command line. Parses, validates and calls the pieces.

Each subcommand lives in ``sb3_toss/commands/<name>.py`` with ``register(subparsers)`` and
``run(args)``. Bad input (a :class:`~sb3_toss.errors.UsageError`: a bad argument, setting or
file) becomes one line on stderr and exit code 2; Ctrl-C exits 130 after the command has
saved what it had. Any other exception is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from sb3_toss.errors import UsageError, first_line

COMMANDS = (
    "demo",
    "train",
    "pt_table",
    "evaluate",
    "arrange",
    "render",
    "tune",
    "export",
    "reproduce",
)

__all__ = ["UsageError", "build_parser", "main"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # argparse's own errors: one line, exit 2
        self.exit(2, f"sb3-toss: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="sb3-toss", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=_version())
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name in COMMANDS:
        try:
            module = importlib.import_module(f"sb3_toss.commands.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"sb3_toss.commands.{name}":
                raise
            continue  # a subcommand not built yet
        module.register(sub)
    return parser


def _version() -> str:
    from sb3_toss import __version__

    return f"sb3-toss {__version__}"


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        result = args.run(args)
    except UsageError as exc:
        print(f"sb3-toss {args.command}: error: {first_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sb3-toss {args.command}: interrupted", file=sys.stderr)
        return 130
    return int(result or 0)


if __name__ == "__main__":
    sys.exit(main())
