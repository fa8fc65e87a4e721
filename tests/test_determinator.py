"""f1/f2 at their breakpoints and policy scoring on a hand-built three-environment example."""

import math

import pytest

from sb3_toss.determinator import (
    EnvironmentOutcome,
    PolicyScore,
    best_policy,
    f1_accuracy,
    f2_efficiency,
    score_policy_patterns,
)
from sb3_toss.patterns import ALL_CPATTERNS, parse_cpattern

P = parse_cpattern


@pytest.mark.parametrize(
    ("distance", "expected"), [(0.0, 1.0), (0.05, 0.5), (0.1, 0.0), (0.3, 0.0), (math.inf, 0.0)]
)
def test_f1_breakpoints(distance, expected):
    assert f1_accuracy(distance, 0.1) == pytest.approx(expected)


def test_f1_validation():
    with pytest.raises(ValueError, match=r"spacing=0\.0 must be positive"):
        f1_accuracy(0.0, 0.0)
    with pytest.raises(ValueError, match=r"distance=-0\.1 must not be negative"):
        f1_accuracy(-0.1, 0.1)


def test_f2_breakpoints():
    assert f2_efficiency(14.0, 14.0, 10.0) == 0.0
    assert f2_efficiency(10.0, 14.0, 10.0) == 1.0
    assert f2_efficiency(12.0, 14.0, 10.0) == pytest.approx(0.5)
    # outside the range: clipped
    assert f2_efficiency(20.0, 14.0, 10.0) == 0.0
    assert f2_efficiency(5.0, 14.0, 10.0) == 1.0
    # equal ends: nothing to gain, 1 when no slower than the common time
    assert f2_efficiency(10.0, 10.0, 10.0) == 1.0
    assert f2_efficiency(11.0, 10.0, 10.0) == 0.0
    with pytest.raises(ValueError, match="t=nan"):
        f2_efficiency(float("nan"), 14.0, 10.0)


ENVS = [
    # PP: f1 1, f2 0    PT: f1 0.8, f2 1
    EnvironmentOutcome(0, P("C1F1M0"), 0.0, 14.0, 0.02, 10.0, 0.1),
    # PP: f1 0.9, f2 0  PT: f1 0.5, f2 1
    EnvironmentOutcome(1, P("C3F2M1"), 0.01, 12.0, 0.05, 8.0, 0.1),
    # PP: f1 1, f2 1 (equal times)   PT: f1 0 (box lost), f2 1
    EnvironmentOutcome(2, "C5F1M4", 0.0, 10.0, 0.2, 10.0, 0.1),
]
POLICIES = [
    frozenset(),
    frozenset({P("C1F1M0")}),
    frozenset({P("C1F1M0"), P("C3F2M1")}),
    frozenset({P("C1F1M0"), P("C3F2M1"), P("C5F1M4")}),
]
# (f1, f2) per policy, by hand from the comments above
EXPECTED = [
    ((1 + 0.9 + 1) / 3, (0 + 0 + 1) / 3),
    ((0.8 + 0.9 + 1) / 3, (1 + 0 + 1) / 3),
    ((0.8 + 0.5 + 1) / 3, 1.0),
    ((0.8 + 0.5 + 0) / 3, 1.0),
]


def test_score_policy_patterns_hand_computed():
    scores = score_policy_patterns(ENVS, POLICIES)
    assert [s.name for s in scores] == ["P0", "P1", "P2", "P3"]
    for score, (f1, f2) in zip(scores, EXPECTED, strict=True):
        assert score.f1 == pytest.approx(f1)
        assert score.f2 == pytest.approx(f2)
        assert score.total == pytest.approx(f1 + f2)
    assert [round(s.total, 6) for s in scores] == [1.3, 1.566667, 1.766667, 1.433333]
    best = best_policy(scores)
    assert best.name == "P2" and best.index == 2
    assert best.tossed == POLICIES[2]


def test_best_policy_tie_goes_to_lower_index():
    # P3 adds a pattern no environment has: same score as P2, P2 wins
    policies = POLICIES[:3] + [POLICIES[2] | {P("C3F3M0")}]
    scores = score_policy_patterns(ENVS, policies)
    assert scores[3].total == scores[2].total
    assert best_policy(scores).index == 2
    assert (
        best_policy([PolicyScore(5, "P5", 0.5, 0.5, 1.0), PolicyScore(1, "P1", 1, 0, 1.0)]).index
        == 1
    )


def test_validation():
    with pytest.raises(ValueError, match="no environment outcomes"):
        score_policy_patterns([], POLICIES)
    with pytest.raises(ValueError, match="no policy scores"):
        best_policy([])
    with pytest.raises(ValueError, match="unknown C-pattern 'C7F1M6'"):
        EnvironmentOutcome(0, "C7F1M6", 0.0, 14.0, 0.0, 9.5, 0.1)
    with pytest.raises(
        ValueError, match=r"pt_distance=-0\.1 of environment 3 must not be negative"
    ):
        EnvironmentOutcome(3, "C1F1M0", 0.0, 14.0, -0.1, 9.5, 0.1)
    with pytest.raises(ValueError, match=r"spacing=0\.0 of environment 0 must be positive"):
        EnvironmentOutcome(0, "C1F1M0", 0.0, 14.0, 0.0, 9.5, 0.0)


def test_repair_time_of_a_failed_toss_counts_against_f2_only_for_tossing_policies():
    # PP takes 10 s, PT 4 s; the toss failed and its repair (a PP) costs another 10 s.
    env = EnvironmentOutcome(
        env_id=0,
        cpattern="C1F1M0",
        pp_distance=0.0,
        pp_time=10.0,
        pt_distance=math.inf,
        pt_time=4.0,
        spacing=0.1,
        pt_repair_time=10.0,
    )
    ok = EnvironmentOutcome(
        env_id=1,
        cpattern="C1F1M0",
        pp_distance=0.0,
        pp_time=10.0,
        pt_distance=0.05,
        pt_time=4.0,
        spacing=0.1,
    )
    all_pp, all_pt = score_policy_patterns([env, ok], [frozenset(), frozenset(ALL_CPATTERNS)])
    assert (all_pp.f1, all_pp.f2) == (1.0, 0.0)
    # Failed toss: f1 0, f2 (10 - 14) / (10 - 4) clipped to 0; good toss: f1 0.5, f2 1.
    assert all_pt.f1 == pytest.approx(0.25)
    assert all_pt.f2 == pytest.approx(0.5)
