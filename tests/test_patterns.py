"""C-patterns on hand-built grids, scenes on request, ranking, policy patterns, spearman."""

import math

import numpy as np
import pytest

from sb3_toss.patterns import (
    ALL_CPATTERNS,
    CPattern,
    classify_slot,
    paper_table,
    paper_table2,
    parse_cpattern,
    parse_policy_pattern,
    policy_patterns,
    rank_cpatterns,
    scene_for_pattern,
    side_kinds,
    spearman,
)

P = parse_cpattern

# 4 x 5 grids: "T" target slot (free), "#" preplaced box, "." free slot.
GRIDS = {
    # interior slot; the diagonal box at (0, 0) is no contact
    "C1F1M0": ["#....", ".T...", ".....", "....#"],
    "C2F1M1": ["..#..", "..T..", ".....", "....."],
    "C3F1M2": [".....", "..#..", "..T#.", "#...#"],
    "C4F1M3": [".#...", "#T...", ".#...", "....."],
    "C5F1M4": [".....", "...#.", "..#T#", "...#."],
    "C2F2M0": ["..T..", ".....", "#####", "#####"],
    "C3F2M1": [".....", "....#", ".#...", ".T..."],
    "C4F2M2": ["#....", "T....", "#....", "....."],
    "C5F2M3": [".....", "....#", "...#T", "....#"],
    "C3F3M0": ["T....", ".....", ".....", "....."],
    "C4F3M1": [".....", ".....", "....#", "....T"],
    "C5F3M2": ["...#T", "....#", ".....", "....."],
}


def parse_grid(lines):
    occupied = np.array([[ch == "#" for ch in line] for line in lines])
    (row,), (col,) = np.nonzero(np.array([[ch == "T" for ch in line] for line in lines]))
    return occupied, int(row), int(col)


def test_all_cpatterns_in_spec_order():
    assert [p.name for p in ALL_CPATTERNS] == [
        "C1F1M0", "C2F1M1", "C3F1M2", "C4F1M3", "C5F1M4",
        "C2F2M0", "C3F2M1", "C4F2M2", "C5F2M3",
        "C3F3M0", "C4F3M1", "C5F3M2",
    ]  # fmt: skip
    assert set(GRIDS) == {p.name for p in ALL_CPATTERNS}


@pytest.mark.parametrize("name", list(GRIDS))
def test_classify_hand_built_grid(name):
    occupied, row, col = parse_grid(GRIDS[name])
    assert occupied.shape == (4, 5)
    assert classify_slot(occupied, row, col) == P(name)


def test_side_kinds_order():
    occupied, row, col = parse_grid(GRIDS["C5F3M2"])
    assert (row, col) == (0, 4)
    # (-row, +row, -col, +col)
    assert side_kinds(occupied, row, col) == ("wall", "box", "box", "wall")
    occupied, row, col = parse_grid(GRIDS["C3F1M2"])
    assert side_kinds(occupied, row, col) == ("box", "free", "free", "box")


def test_classify_rejects_bad_slots():
    occupied, _, _ = parse_grid(GRIDS["C2F1M1"])
    with pytest.raises(ValueError, match=r"slot \(0, 2\) is occupied"):
        classify_slot(occupied, 0, 2)
    with pytest.raises(ValueError, match=r"row=4 is outside the 4 x 5 grid \(0\.\.3\)"):
        classify_slot(occupied, 4, 0)
    with pytest.raises(ValueError, match=r"col=-1 is outside"):
        classify_slot(occupied, 0, -1)


@pytest.mark.parametrize("pattern", ALL_CPATTERNS, ids=str)
def test_scene_for_pattern_many_seeds(pattern):
    occupancies = set()
    for seed in range(40):
        occupied, (row, col) = scene_for_pattern(pattern, rng=seed)
        assert occupied.shape == (4, 5) and occupied.dtype == bool
        assert not occupied[row, col]
        assert classify_slot(occupied, row, col) == pattern
        occupancies.add(occupied.tobytes())
    # the rest of the grid is random, not one fixed layout
    assert len(occupancies) > 10


def test_scene_fill_extremes():
    occupied, (row, col) = scene_for_pattern("C3F1M2", rng=1, fill=0.0)
    assert occupied.sum() == 2
    occupied, (row, col) = scene_for_pattern("C3F1M2", rng=1, fill=1.0)
    # everything but the slot and its two free interior neighbours
    assert occupied.sum() == 20 - 3
    with pytest.raises(ValueError, match="no slot of a 2 x 2 grid has 0 walls"):
        scene_for_pattern("C1F1M0", rows=2, cols=2)


def test_cpattern_validation_and_parsing():
    assert P("c3f1m2") == CPattern(3, 1, 2)
    assert CPattern(3, 1, 2).name == "C3F1M2"
    with pytest.raises(ValueError, match=r"unknown C-pattern 'C6F1M5': expected one of C1F1M0, "):
        P("C6F1M5")
    with pytest.raises(ValueError, match=r"unknown C-pattern 'C1F2M0'"):
        P("C1F2M0")
    with pytest.raises(ValueError, match=r"n_fixed=4 must be 1 to 3"):
        CPattern(5, 4, 1)
    with pytest.raises(ValueError, match=r"n_movable=3 must be 0 to 2 when n_fixed=3"):
        CPattern(6, 3, 3)
    with pytest.raises(ValueError, match=r"n_contacts=4 must equal n_fixed \+ n_movable = 3"):
        CPattern(4, 1, 2)


def test_paper_tables():
    table = paper_table()
    assert len(table) == 12
    assert table[P("C3F2M1")] == 83.0
    assert table[P("C5F1M4")] == 0.0
    assert table[P("C5F3M2")] is None
    table2 = paper_table2()
    assert table2[P("C4F2M2")] == {"O1": 100, "O2": 70, "O3": 100, "U1": 90, "U2": 90, "U3": 100}
    assert table2[P("C5F3M2")]["O2"] == 60
    assert table2[P("C3F1M2")]["U1"] == 80


def test_paper_ranking_and_p6():
    ranks = rank_cpatterns(paper_table())
    assert len(ranks) == 9
    assert ranks[0] == (P("C1F1M0"), P("C2F2M0"), P("C3F3M0"))
    assert ranks[2] == (P("C2F1M1"), P("C4F3M1"))
    assert ranks[-1] == (P("C5F3M2"),)
    policies = policy_patterns(ranks)
    assert len(policies) == 10
    assert policies[0] == frozenset()
    assert policies[9] == frozenset(ALL_CPATTERNS)
    expected_p6 = {
        "C1F1M0", "C2F2M0", "C3F3M0", "C3F2M1", "C2F1M1",
        "C4F3M1", "C4F2M2", "C3F1M2", "C5F2M3",
    }  # fmt: skip
    assert {p.name for p in policies[6]} == expected_p6


def test_ranking_ties_missing_and_nan():
    ranks = rank_cpatterns({"C1F1M0": 50, "C2F1M1": 50.0, "C3F1M2": 80, "C4F1M3": float("nan")})
    assert ranks[0] == (P("C3F1M2"),)
    assert ranks[1] == (P("C1F1M0"), P("C2F1M1"))
    assert len(ranks) == 3
    assert len(ranks[2]) == 9 and P("C4F1M3") in ranks[2]
    distinct = rank_cpatterns({p: float(i) for i, p in enumerate(ALL_CPATTERNS)})
    assert len(distinct) == 12 and distinct[0] == (ALL_CPATTERNS[-1],)
    assert len(policy_patterns(distinct)) == 13
    assert len(policy_patterns(distinct, at_least=10)) == 13  # never cut
    assert rank_cpatterns({}) == [ALL_CPATTERNS]
    with pytest.raises(ValueError, match="unknown C-pattern 'C9'"):
        rank_cpatterns({"C9": 1.0})


def test_a_table_with_few_ranks_tosses_everything_from_its_last_rank_on():
    """A measured table of two distinct rates (one trial per pattern) still has P0..P9: P2
    and after toss all 12 patterns; P1 the better ones alone."""
    rates = {p: 100.0 if i < 4 else 0.0 for i, p in enumerate(ALL_CPATTERNS)}
    policies = policy_patterns(rank_cpatterns(rates), at_least=10)
    assert len(policies) == 10
    assert policies[0] == frozenset()
    assert policies[1] == frozenset(ALL_CPATTERNS[:4])
    assert all(policies[k] == frozenset(ALL_CPATTERNS) for k in range(2, 10))


def test_parse_policy_pattern():
    assert parse_policy_pattern("P6", 10) == 6
    assert parse_policy_pattern("p0", 10) == 0
    assert parse_policy_pattern("P9", 10) == 9
    with pytest.raises(ValueError, match=r"unknown policy pattern 'P12': expected P0\.\.P9"):
        parse_policy_pattern("P12", 10)
    with pytest.raises(ValueError, match=r"unknown policy pattern 'P10'"):
        parse_policy_pattern("P10", 10)
    with pytest.raises(ValueError, match=r"unknown policy pattern 'Q1'"):
        parse_policy_pattern("Q1", 10)


def test_spearman():
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    # ranks (1, 2.5, 2.5, 4) vs (1, 2, 3, 4): 4.5 / sqrt(4.5 * 5) = sqrt(0.9)
    assert spearman([1, 2, 2, 3], [1, 2, 3, 4]) == pytest.approx(math.sqrt(0.9))
    # monotone transforms do not matter
    assert spearman([0.1, 5, 3], [1, 100, 50]) == pytest.approx(1.0)
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3]))
    with pytest.raises(ValueError, match="equal length"):
        spearman([1, 2], [1, 2, 3])
