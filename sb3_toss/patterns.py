"""Contact patterns (C-patterns) of a grid slot, their ranking and the policy patterns.

A box in its slot touches the floor (always; fixed) and, on each of its four sides, nothing,
a container wall (fixed) or a preplaced box (movable). ``CXFYMZ``: X contacts = Y fixed +
Z movable (docs/design.md, section 3). Ranking the patterns by PT success rate gives the policy
patterns ``P0`` (all PP) ... ``Pn`` (all PT) (docs/design.md, section 4).
"""

from __future__ import annotations

import csv
import math
import numbers
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib.resources import files

import numpy as np

from sb3_toss.errors import UsageError

# Order of the four sides everywhere in this module.
SIDES = ("-row", "+row", "-col", "+col")
_STEPS = ((-1, 0), (1, 0), (0, -1), (0, 1))


@dataclass(frozen=True, order=True)
class CPattern:
    """A contact pattern ``C{n_contacts}F{n_fixed}M{n_movable}``.

    :param n_contacts: number of contact surfaces, floor included
    :param n_fixed: fixed surfaces: the floor plus 0-2 walls (walls meet at most at a corner)
    :param n_movable: movable surfaces: neighbouring boxes, at most the sides left by the walls
    """

    n_contacts: int
    n_fixed: int
    n_movable: int

    def __post_init__(self) -> None:
        for name in ("n_contacts", "n_fixed", "n_movable"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, numbers.Integral):
                raise UsageError(f"{name}={value!r} must be an integer")
            object.__setattr__(self, name, int(value))
        c, f, m = self.n_contacts, self.n_fixed, self.n_movable
        if not 1 <= f <= 3:
            raise UsageError(f"n_fixed={f} must be 1 to 3 (the floor plus at most two walls)")
        if not 0 <= m <= 5 - f:
            raise UsageError(
                f"n_movable={m} must be 0 to {5 - f} when n_fixed={f} (a slot has four sides)"
            )
        if c != f + m:
            raise UsageError(f"n_contacts={c} must equal n_fixed + n_movable = {f + m}")

    @property
    def name(self) -> str:
        """Label like ``"C3F1M2"``."""
        return f"C{self.n_contacts}F{self.n_fixed}M{self.n_movable}"

    @property
    def n_walls(self) -> int:
        """Number of container walls around the slot (fixed surfaces minus the floor)."""
        return self.n_fixed - 1

    def __str__(self) -> str:
        return self.name


def _cp(f: int, m: int) -> CPattern:
    return CPattern(f + m, f, m)


# The fixed order of the 12 (docs/design.md, section 3): by number of fixed surfaces, then
# of movable ones.
ALL_CPATTERNS: tuple[CPattern, ...] = tuple(_cp(f, m) for f in (1, 2, 3) for m in range(6 - f))
_BY_NAME = {p.name: p for p in ALL_CPATTERNS}


def parse_cpattern(text: str | CPattern) -> CPattern:
    """C-pattern from its label (case-insensitive), e.g. ``parse_cpattern("C3F1M2")``."""
    if isinstance(text, CPattern):
        return text
    key = text.strip().upper() if isinstance(text, str) else None
    if key not in _BY_NAME:
        raise UsageError(f"unknown C-pattern {text!r}: expected one of {', '.join(_BY_NAME)}")
    return _BY_NAME[key]


# --------------------------------------------------------------------------- grid geometry


def _check_grid(occupied: np.ndarray) -> np.ndarray:
    grid = np.asarray(occupied)
    if grid.ndim != 2:
        raise UsageError(f"occupancy grid of shape {grid.shape} must be 2-D (rows x cols)")
    if grid.shape[0] < 2 or grid.shape[1] < 2:
        # In a single row or column three walls would meet at a slot: not a container grid.
        raise UsageError(
            f"occupancy grid of shape {grid.shape} needs at least 2 rows and 2 columns"
        )
    return grid.astype(bool)


def _check_slot(grid: np.ndarray, row: int, col: int) -> None:
    rows, cols = grid.shape
    for name, value, size in (("row", row, rows), ("col", col, cols)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise UsageError(f"{name}={value!r} must be an integer")
        if not 0 <= value < size:
            raise UsageError(f"{name}={value} is outside the {rows} x {cols} grid (0..{size - 1})")


def side_kinds(occupied: np.ndarray, row: int, col: int) -> tuple[str, str, str, str]:
    """What borders each side of slot ``(row, col)``: ``"wall"``, ``"box"`` or ``"free"``.

    Sides in the order ``(-row, +row, -col, +col)`` (:data:`SIDES`). A side outside the grid is
    a container wall; an occupied neighbouring slot is a box.

    :param occupied: ``rows x cols`` boolean occupancy of the grid
    :param row: slot row
    :param col: slot column
    """
    grid = _check_grid(occupied)
    _check_slot(grid, row, col)
    rows, cols = grid.shape
    kinds = []
    for dr, dc in _STEPS:
        r, c = row + dr, col + dc
        if not (0 <= r < rows and 0 <= c < cols):
            kinds.append("wall")
        elif grid[r, c]:
            kinds.append("box")
        else:
            kinds.append("free")
    return tuple(kinds)  # type: ignore[return-value]


def classify_slot(occupied: np.ndarray, row: int, col: int) -> CPattern:
    """C-pattern of the free slot ``(row, col)``: floor + walls fixed, neighbour boxes movable.

    :param occupied: ``rows x cols`` boolean occupancy of the grid
    :param row: slot row
    :param col: slot column
    """
    kinds = side_kinds(occupied, row, col)
    if np.asarray(occupied, dtype=bool)[row, col]:
        raise UsageError(f"slot ({row}, {col}) is occupied: only a free slot has a C-pattern")
    walls, boxes = kinds.count("wall"), kinds.count("box")
    return _cp(1 + walls, boxes)


def _as_rng(rng: np.random.Generator | int | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    return np.random.default_rng(rng)


def scene_for_pattern(
    pattern: CPattern | str,
    rows: int = 4,
    cols: int = 5,
    rng: np.random.Generator | int | None = None,
    fill: float = 0.5,
) -> tuple[np.ndarray, tuple[int, int]]:
    """Random grid occupancy with a free target slot of the requested C-pattern.

    The slot is drawn among those with the pattern's number of walls (corner: 2, edge: 1,
    interior: 0); ``n_movable`` of its in-grid neighbours, chosen at random, hold boxes and the
    others stay free; every other slot is occupied with probability ``fill``.

    :param pattern: the C-pattern wanted (or its label)
    :param rows: grid rows
    :param cols: grid columns
    :param rng: generator or seed
    :param fill: occupancy probability of the slots not next to the target
    :return: ``(occupied, (row, col))``, ``occupied`` a ``rows x cols`` bool array
    """
    pattern = parse_cpattern(pattern)
    for name, value in (("rows", rows), ("cols", cols)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 2:
            raise UsageError(f"{name}={value!r} must be an integer of at least 2")
    if not 0.0 <= fill <= 1.0:
        raise UsageError(f"fill={fill} must be a probability in [0, 1]")
    gen = _as_rng(rng)

    def n_walls(r: int, c: int) -> int:
        return (r == 0) + (r == rows - 1) + (c == 0) + (c == cols - 1)

    slots = [(r, c) for r in range(rows) for c in range(cols) if n_walls(r, c) == pattern.n_walls]
    if not slots:
        raise UsageError(
            f"no slot of a {rows} x {cols} grid has {pattern.n_walls} walls, as {pattern} needs"
        )
    row, col = slots[gen.integers(len(slots))]
    occupied = gen.random((rows, cols)) < fill
    neighbours = [
        (row + dr, col + dc) for dr, dc in _STEPS if 0 <= row + dr < rows and 0 <= col + dc < cols
    ]
    boxed = set(gen.choice(len(neighbours), size=pattern.n_movable, replace=False).tolist())
    for i, (r, c) in enumerate(neighbours):
        occupied[r, c] = i in boxed
    occupied[row, col] = False
    return occupied, (row, col)


# --------------------------------------------------------------------------- paper tables


def _read_csv(filename: str) -> list[dict[str, str]]:
    resource = files("sb3_toss") / "data" / filename
    with resource.open("r", encoding="utf-8", newline="") as handle:
        return list(csv.DictReader(handle))


def _rate(text: str) -> float | None:
    text = text.strip()
    return None if text in ("", "-") else float(text)


def paper_table() -> dict[CPattern, float | None]:
    """The paper's Table I: PT success rate [%] per C-pattern, ``None`` where not measured."""
    return {
        parse_cpattern(row["pattern"]): _rate(row["rate"]) for row in _read_csv("paper_table1.csv")
    }


def paper_table2() -> dict[CPattern, dict[str, float | None]]:
    """The paper's Table II: real-world PT success [%] per C-pattern and object (O1-O3, U1-U3)."""
    table = {}
    for row in _read_csv("paper_table2.csv"):
        pattern = parse_cpattern(row.pop("pattern"))
        table[pattern] = {obj: _rate(value) for obj, value in row.items()}
    return table


# --------------------------------------------------------------------------- ranking


def rank_cpatterns(rates: Mapping[CPattern | str, float | None]) -> list[tuple[CPattern, ...]]:
    """Group the 12 C-patterns into ranks by PT success rate, highest first.

    Equal rates share a rank; patterns whose rate is ``None``, NaN or missing from ``rates``
    form the last rank together. Within a rank patterns keep the fixed order.

    :param rates: C-pattern (or label) -> success rate (any unit, e.g. %)
    """
    measured: dict[CPattern, float] = {}
    seen: set[CPattern] = set()
    for key, value in rates.items():
        pattern = parse_cpattern(key)
        if pattern in seen:
            raise UsageError(f"C-pattern {pattern} is given twice")
        seen.add(pattern)
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise UsageError(f"rate {value!r} of {pattern} must be a number or None")
        if math.isnan(value):
            continue  # pandas writes unmeasured cells as NaN
        if math.isinf(value):
            raise UsageError(f"rate {value} of {pattern} must be finite")
        measured[pattern] = float(value)
    ranks: list[tuple[CPattern, ...]] = []
    for rate in sorted(set(measured.values()), reverse=True):
        ranks.append(tuple(p for p in ALL_CPATTERNS if measured.get(p) == rate))
    unmeasured = tuple(p for p in ALL_CPATTERNS if p not in measured)
    if unmeasured:
        ranks.append(unmeasured)
    return ranks


def policy_patterns(
    ranks: Sequence[Sequence[CPattern]], at_least: int = 0
) -> list[frozenset[CPattern]]:
    """Policy patterns from ranks: ``P_k`` tosses the C-patterns of the first ``k`` ranks.

    ``P0`` is the empty set (all PP); the last, ``P_len(ranks)``, tosses every ranked pattern.

    :param ranks: output of :func:`rank_cpatterns`
    :param at_least: this many patterns at the least: a table with fewer ranks tosses every
        ranked pattern from ``P_len(ranks)`` on (so that the paper's ``P0..P9`` exist
        whatever a measured table's ties)
    """
    policies = [frozenset()]
    tossed: set[CPattern] = set()
    for rank in ranks:
        for pattern in rank:
            pattern = parse_cpattern(pattern)
            if pattern in tossed:
                raise UsageError(f"C-pattern {pattern} appears in more than one rank")
            tossed.add(pattern)
        policies.append(frozenset(tossed))
    return policies + [policies[-1]] * max(0, at_least - len(policies))


def policy_name(index: int) -> str:
    """Label ``"P{index}"`` of a policy pattern."""
    return f"P{index}"


def parse_policy_pattern(text: str, n: int) -> int:
    """Index of a policy pattern label such as ``"P6"``, out of ``n`` patterns ``P0..P{n-1}``.

    :param text: label, case-insensitive
    :param n: number of policy patterns
    """
    if n < 1:
        raise UsageError(f"n={n} policy patterns: there is always at least P0")
    match = re.fullmatch(r"[Pp](\d+)", text.strip()) if isinstance(text, str) else None
    if match is None or int(match.group(1)) >= n:
        raise UsageError(f"unknown policy pattern {text!r}: expected P0..P{n - 1}")
    return int(match.group(1))


# --------------------------------------------------------------------------- statistics


def _average_ranks(values: np.ndarray) -> np.ndarray:
    order = np.argsort(values, kind="stable")
    ordered = values[order]
    ranks = np.empty(len(values), dtype=float)
    start = 0
    while start < len(values):
        stop = start + 1
        while stop < len(values) and ordered[stop] == ordered[start]:
            stop += 1
        # Ties get the mean of the 1-based ranks they span.
        ranks[order[start:stop]] = (start + stop + 1) / 2.0
        start = stop
    return ranks


def spearman(a: Sequence[float], b: Sequence[float]) -> float:
    """Spearman rank correlation, ties given their average rank.

    Returns NaN when either side is constant (no ranking to correlate).

    :param a: first sample
    :param b: second sample, same length, at least 2
    """
    x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    if x.ndim != 1 or x.shape != y.shape:
        raise UsageError(
            f"spearman needs two 1-D samples of equal length, got {x.shape} and {y.shape}"
        )
    if len(x) < 2:
        raise UsageError(f"spearman needs at least 2 pairs, got {len(x)}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise UsageError("spearman needs finite values (drop unmeasured patterns first)")
    rx, ry = _average_ranks(x), _average_ranks(y)
    dx, dy = rx - rx.mean(), ry - ry.mean()
    denom = math.sqrt(float(dx @ dx) * float(dy @ dy))
    if denom == 0.0:
        return math.nan
    return float(dx @ dy) / denom
