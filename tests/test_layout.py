"""The walls between the packages the README's layout names: the simulator imports nothing of
the learner, the learner nothing of the simulator, the pure modules neither."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imported(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


@pytest.mark.parametrize(
    "folder, banned",
    [
        ("envs", ("sb3_toss.bdqn",)),
        ("sb3_toss/bdqn", ("sb3_toss.envs", "envs", "pybullet")),
    ],
)
def test_packages_keep_their_walls(folder, banned):
    for path in sorted((ROOT / folder).glob("*.py")):
        bad = [n for n in imported(path) if n.startswith(banned)]
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


@pytest.mark.parametrize("module", ["reward", "objects", "patterns", "determinator", "outcome"])
def test_pure_modules_import_neither_pybullet_nor_the_simulator(module):
    names = imported(ROOT / "sb3_toss" / f"{module}.py")
    assert not [n for n in names if n.startswith(("pybullet", "sb3_toss.envs", "envs"))]
