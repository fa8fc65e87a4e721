"""Reward eqs. 2-5 and the prior reward at every breakpoint, against hand-computed values."""

import math

import pytest

from sb3_toss.outcome import TossOutcome
from sb3_toss.reward import (
    RewardConfig,
    angle_term,
    distance_term,
    position_reward,
    prior_reward,
    release_reward,
    reward_terms,
    rotation_reward,
    toss_reward,
)

CFG = RewardConfig()


def outcome(**kw):
    base = dict(released=True, d_x=0.0, d_y=0.0, d_z=0.30, theta_roll=0.0, theta_yaw=0.0)
    base.update(kw)
    return TossOutcome(**base)


def r_x(d):
    return reward_terms(outcome(d_x=d))["r_x"]


def r_y(d):
    return reward_terms(outcome(d_y=d))["r_y"]


@pytest.mark.parametrize(
    ("d", "expected"),
    [(0.0, 1.0), (0.03, 1.0), (0.09, 0.5), (0.12, 0.25), (0.15, 0.0), (0.2, 0.0), (-0.09, 0.5)],
)
def test_r_x_breakpoints(d, expected):
    assert r_x(d) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize(
    ("d", "expected"),
    [(0.0, 1.0), (0.03, 1.0), (0.045, 0.5), (0.06, 0.0), (0.1, 0.0), (math.inf, 0.0)],
)
def test_r_y_breakpoints(d, expected):
    assert r_y(d) == pytest.approx(expected, abs=1e-12)


def test_paper_formula_equals_ramp():
    # -d/(h-l) + h/(h-l), the paper's way of writing it, at an arbitrary point of the ramp
    d, low, high = 0.1, 0.03, 0.15
    assert distance_term(d, low, high) == pytest.approx(-d / (high - low) + high / (high - low))


def test_r_z():
    assert reward_terms(outcome(d_z=0.30))["r_z"] == 0.0
    assert reward_terms(outcome(d_z=0.45))["r_z"] == 0.0
    assert reward_terms(outcome(d_z=0.2999))["r_z"] == -1.0
    assert reward_terms(outcome(d_z=0.0))["r_z"] == -1.0


@pytest.mark.parametrize(
    ("theta", "expected"), [(0.0, 1.0), (180.0, 0.25), (360.0, 0.0), (400.0, 0.0), (-180.0, 0.25)]
)
def test_r_roll(theta, expected):
    assert reward_terms(outcome(theta_roll=theta))["r_roll"] == pytest.approx(expected)
    assert angle_term(theta, 360.0) == pytest.approx(expected)


def test_r_yaw():
    assert reward_terms(outcome(theta_yaw=90.0))["r_yaw"] == pytest.approx(0.25)
    assert reward_terms(outcome(theta_yaw=0.0))["r_yaw"] == 1.0
    assert reward_terms(outcome(theta_yaw=180.0))["r_yaw"] == 0.0
    assert reward_terms(outcome(theta_yaw=200.0))["r_yaw"] == 0.0
    # R_lr sums both: roll 360 -> 0, yaw 90 -> 0.25
    assert rotation_reward(360.0, 90.0) == pytest.approx(0.25)


def test_r_tr():
    assert release_reward(True) == 1.0
    assert release_reward(False) == -10.0
    assert reward_terms(outcome(released=False))["r_tr"] == -10.0


def test_perfect_toss_is_five():
    # 1 + (1 + 1) + (1 + 1 + 0)
    assert toss_reward(outcome()) == pytest.approx(5.0)


def test_full_reward_hand_computed():
    cfg = RewardConfig(alpha=2.0, beta=0.5)
    o = outcome(d_x=0.09, d_y=0.01, d_z=0.31, theta_roll=180.0, theta_yaw=90.0)
    # R_tr = 1; R_lr = 0.25 + 0.25 = 0.5; R_lp = 0.5 + 1 + 0 = 1.5
    # R = 1 + 2 * 0.5 + 0.5 * 1.5 = 2.75
    assert toss_reward(o, cfg) == pytest.approx(2.75)
    terms = reward_terms(o, cfg)
    assert set(terms) >= {"r_tr", "r_roll", "r_yaw", "r_x", "r_y", "r_z", "reward"}
    assert terms["reward"] == pytest.approx(2.75)


def test_failure_that_fell_off():
    cfg = RewardConfig(alpha=2.0, beta=0.5)
    o = outcome(released=False, d_x=0.5, d_y=0.5, d_z=0.05, theta_roll=90.0, theta_yaw=400.0)
    # -10 + 2 * (0.5625 + 0) + 0.5 * (0 + 0 - 1) = -10 + 1.125 - 0.5
    assert toss_reward(o, cfg) == pytest.approx(-9.375)


def test_position_reward_sum():
    assert position_reward(0.09, 0.045, 0.2) == pytest.approx(0.5 + 0.5 - 1.0, abs=1e-12)


def test_prior_mode():
    cfg = RewardConfig(mode="prior")
    clean = outcome(d_x=0.5, theta_roll=300.0)
    # 1 + (1 - 0/4) + 1 + 0: landing terms do not count in the prior stage
    assert toss_reward(clean, cfg) == pytest.approx(3.0)
    messy = outcome(neighbour_contacts=1, wall_contacts=1, finger_contact=True)
    # 1 + (1 - 2/4) + 0 + 0
    assert toss_reward(messy, cfg) == pytest.approx(1.5)
    crashed = outcome(released=False, neighbour_contacts=4, wall_contacts=2, d_z=0.1)
    # -10 + (1 - 4/4) + 1 - 1
    assert toss_reward(crashed, cfg) == pytest.approx(-10.0)
    # prior_reward ignores the mode; in main mode toss_reward differs
    assert prior_reward(messy) == pytest.approx(1.5)
    assert toss_reward(messy) == pytest.approx(5.0)
    assert reward_terms(messy, cfg)["r_collision"] == pytest.approx(0.5)


def test_config_validation_messages():
    with pytest.raises(ValueError, match=r"d_x_l=0\.2 must be below d_x_h=0\.15"):
        RewardConfig(d_x_l=0.2)
    with pytest.raises(ValueError, match=r"d_y_l=0\.06 must be below d_y_h=0\.06"):
        RewardConfig(d_y_l=0.06)
    with pytest.raises(ValueError, match=r"alpha=nan must be finite"):
        RewardConfig(alpha=float("nan"))
    with pytest.raises(ValueError, match=r"theta_bar_roll=0\.0 must be positive"):
        RewardConfig(theta_bar_roll=0)
    with pytest.raises(ValueError, match=r"unknown reward mode 'pre'"):
        RewardConfig(mode="pre")
    with pytest.raises(ValueError, match=r"beta='1' must be a number"):
        RewardConfig(beta="1")


def test_config_dict_roundtrip_and_replace():
    cfg = RewardConfig(alpha=2, d_x_h=0.2)
    assert RewardConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.to_dict()["alpha"] == 2.0
    assert cfg.replace(beta=0.5).beta == 0.5
    with pytest.raises(ValueError, match="unknown RewardConfig key.* gamma"):
        RewardConfig.from_dict({"gamma": 0.8})
    with pytest.raises(ValueError, match="d_x_l=0.3 must be below d_x_h=0.2"):
        cfg.replace(d_x_l=0.3)


def test_nan_measurement_rejected():
    with pytest.raises(ValueError, match="d_x=nan"):
        toss_reward(outcome(d_x=float("nan")))
