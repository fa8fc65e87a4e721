"""Fixtures shared by the test modules."""

from __future__ import annotations

from dataclasses import dataclass

import pytest


@dataclass
class CliResult:
    returncode: int
    stdout: str
    stderr: str


@pytest.fixture
def run_cli(capsys):
    """Run ``sb3-toss`` in this process (``main(argv)``): exit code, stdout and stderr."""
    from sb3_toss.cli import main

    def run(*argv: str) -> CliResult:
        capsys.readouterr()  # drop what came before
        try:
            code = main([str(a) for a in argv])
        except SystemExit as exc:  # argparse's own errors and --help
            code = exc.code if isinstance(exc.code, int) else 1
        out = capsys.readouterr()
        return CliResult(int(code), out.out, out.err)

    return run
