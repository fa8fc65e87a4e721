"""Fixtures shared by the test modules."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import dataclass
from typing import Any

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


@pytest.fixture
def fresh_process():
    """Run Python ``code`` in a new interpreter (nothing of this test session imported) and
    return the JSON its last printed line holds."""

    def run(code: str) -> Any:
        result = subprocess.run(
            [sys.executable, "-c", code],
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
            env={**os.environ, "OMP_NUM_THREADS": "1"},
        )
        assert result.returncode == 0, result.stderr
        return json.loads(result.stdout.strip().splitlines()[-1])

    return run
