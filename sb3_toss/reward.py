"""Immediate reward of one toss: the paper's eqs. 2-5 and the prior-knowledge reward.

Pure functions of a :class:`~sb3_toss.outcome.TossOutcome`; no simulator is imported here, so
the reward can be tested, tuned and re-scored offline from logged outcomes.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_toss.errors import UsageError
from sb3_toss.outcome import TossOutcome

REWARD_MODES = ("main", "prior")

# Thresholds that divide by themselves (angle bars) or bound a ramp from above: must be > 0.
_POSITIVE = ("theta_bar_roll", "theta_bar_yaw", "d_x_h", "d_y_h", "d_bar_z")
# Lower ramp ends and weights: zero is meaningful (a ramp from the target itself, a term off).
_NON_NEGATIVE = ("d_x_l", "d_y_l", "alpha", "beta")

# The prior reward saturates at four touched bodies: a slot has four sides.
_MAX_COLLISIONS = 4


@dataclass(frozen=True)
class RewardConfig:
    """Parameters of the toss reward ``R = R_tr + alpha * R_lr + beta * R_lp`` (paper eq. 2).

    Defaults are the paper's values. Angles in degrees, distances in metres.

    :param alpha: weight of the landing-rotation reward ``R_lr``
    :param beta: weight of the landing-position reward ``R_lp``
    :param theta_bar_roll: roll rotation at and beyond which ``r_roll`` is 0
    :param theta_bar_yaw: yaw rotation at and beyond which ``r_yaw`` is 0
    :param d_x_l: X error up to which ``r_x`` is 1 (the collision-free band)
    :param d_x_h: X error from which ``r_x`` is 0
    :param d_y_l: Y error up to which ``r_y`` is 1
    :param d_y_h: Y error from which ``r_y`` is 0
    :param d_bar_z: height of the placement surface; a box ending lower fell off (``r_z = -1``)
    :param r_success: ``R_tr`` on release success
    :param r_failure: ``R_tr`` on release failure
    :param mode: ``"main"`` for eq. 2, ``"prior"`` for the prior-knowledge reward
    """

    alpha: float = 1.0
    beta: float = 1.0
    theta_bar_roll: float = 360.0
    theta_bar_yaw: float = 180.0
    d_x_l: float = 0.03
    d_x_h: float = 0.15
    d_y_l: float = 0.03
    d_y_h: float = 0.06
    d_bar_z: float = 0.30
    r_success: float = 1.0
    r_failure: float = -10.0
    mode: str = "main"

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "mode":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise UsageError(f"{f.name}={value!r} must be a number")
            if not math.isfinite(value):
                raise UsageError(f"{f.name}={value} must be finite")
            # Normalise ints and numpy scalars so that to_dict() round-trips plain floats.
            object.__setattr__(self, f.name, float(value))
        for name in _POSITIVE:
            if getattr(self, name) <= 0.0:
                raise UsageError(f"{name}={getattr(self, name)} must be positive")
        for name in _NON_NEGATIVE:
            if getattr(self, name) < 0.0:
                raise UsageError(f"{name}={getattr(self, name)} must not be negative")
        for axis in ("x", "y"):
            low, high = getattr(self, f"d_{axis}_l"), getattr(self, f"d_{axis}_h")
            if low >= high:
                raise UsageError(f"d_{axis}_l={low} must be below d_{axis}_h={high}")
        if self.mode not in REWARD_MODES:
            raise UsageError(
                f"unknown reward mode {self.mode!r}: expected one of {', '.join(REWARD_MODES)}"
            )

    def to_dict(self) -> dict[str, Any]:
        """Plain dict of every parameter (JSON- and Optuna-friendly)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RewardConfig:
        """Build from a dict; missing keys take their defaults, unknown keys are an error.

        :param data: parameter name -> value
        """
        _check_keys(data)
        return cls(**data)

    def replace(self, **changes: Any) -> RewardConfig:
        """Copy with some parameters changed (validated like a new config)."""
        _check_keys(changes)
        return dataclasses.replace(self, **changes)


def _check_keys(data: dict[str, Any]) -> None:
    known = [f.name for f in dataclasses.fields(RewardConfig)]
    unknown = [key for key in data if key not in known]
    if unknown:
        raise UsageError(
            f"unknown RewardConfig key(s) {', '.join(map(str, unknown))}: "
            f"expected some of {', '.join(known)}"
        )


DEFAULT_REWARD = RewardConfig()


def _finite_or_inf(value: float, name: str) -> float:
    # +-inf is a legitimate "very far / fell away" measurement; NaN is a simulator bug.
    value = float(value)
    if math.isnan(value):
        raise UsageError(f"{name}=nan is not a measurement")
    return value


def angle_term(theta: float, theta_bar: float, name: str = "theta") -> float:
    """One rotation term of eq. 4: ``(theta - bar)^2 / bar^2`` for ``theta <= bar``, else 0.

    ``abs(theta)`` is used: accumulated rotation is non-negative, a sign only says which way.

    :param theta: rotation from release to landing (deg)
    :param theta_bar: threshold (deg), > 0
    :param name: name used in the error message
    """
    theta = abs(_finite_or_inf(theta, name))
    if theta > theta_bar:
        return 0.0
    return (theta - theta_bar) ** 2 / theta_bar**2


def distance_term(d: float, d_l: float, d_h: float, name: str = "d") -> float:
    """One position term of eq. 5: 1 up to ``d_l``, linear down to 0 at ``d_h``, 0 beyond.

    The paper's ``-d / (d_h - d_l) + d_h / (d_h - d_l)`` is written as ``(d_h - d) / (d_h - d_l)``.

    :param d: landing error (m); ``abs(d)`` is used
    :param d_l: end of the full-reward band
    :param d_h: start of the zero band, > ``d_l``
    :param name: name used in the error message
    """
    d = abs(_finite_or_inf(d, name))
    if d <= d_l:
        return 1.0
    if d <= d_h:
        return (d_h - d) / (d_h - d_l)
    return 0.0


def height_term(d_z: float, d_bar_z: float) -> float:
    """``r_z`` of eq. 5: -1 when the box ends below the placement surface, else 0."""
    return -1.0 if _finite_or_inf(d_z, "d_z") < d_bar_z else 0.0


def release_reward(released: bool, cfg: RewardConfig = DEFAULT_REWARD) -> float:
    """``R_tr`` (eq. 3): ``r_success`` on release success, ``r_failure`` otherwise."""
    return cfg.r_success if bool(released) else cfg.r_failure


def rotation_reward(
    theta_roll: float, theta_yaw: float, cfg: RewardConfig = DEFAULT_REWARD
) -> float:
    """``R_lr = r_roll + r_yaw`` (eq. 4), in [0, 2].

    :param theta_roll: roll rotation accumulated from release to landing (deg)
    :param theta_yaw: yaw rotation accumulated from release to landing (deg)
    """
    return angle_term(theta_roll, cfg.theta_bar_roll, "theta_roll") + angle_term(
        theta_yaw, cfg.theta_bar_yaw, "theta_yaw"
    )


def position_reward(
    d_x: float, d_y: float, d_z: float, cfg: RewardConfig = DEFAULT_REWARD
) -> float:
    """``R_lp = r_x + r_y + r_z`` (eq. 5), in [-1, 2].

    :param d_x: landing error along the toss direction (m)
    :param d_y: lateral landing error (m)
    :param d_z: landing height of the box's lowest point (m)
    """
    return (
        distance_term(d_x, cfg.d_x_l, cfg.d_x_h, "d_x")
        + distance_term(d_y, cfg.d_y_l, cfg.d_y_h, "d_y")
        + height_term(d_z, cfg.d_bar_z)
    )


def collision_term(neighbour_contacts: int, wall_contacts: int) -> float:
    """Prior-reward collision score: 1 untouched, minus 1/4 per touched body, floor 0."""
    for name, value in (
        ("neighbour_contacts", neighbour_contacts),
        ("wall_contacts", wall_contacts),
    ):
        if value < 0:
            raise UsageError(f"{name}={value} must not be negative")
    return 1.0 - min(neighbour_contacts + wall_contacts, _MAX_COLLISIONS) / _MAX_COLLISIONS


def opening_term(finger_contact: bool) -> float:
    """Prior-reward opening score: 1 when the box left the fingers cleanly, else 0."""
    return 0.0 if bool(finger_contact) else 1.0


def reward_terms(outcome: TossOutcome, cfg: RewardConfig = DEFAULT_REWARD) -> dict[str, float]:
    """Every reward term of one outcome, for logging; ``reward`` is the one of ``cfg.mode``.

    Keys: ``r_tr, r_roll, r_yaw, r_x, r_y, r_z, r_collision, r_opening, reward``. All terms are
    computed in both modes so that logged rows have the same columns.
    """
    terms = {
        "r_tr": release_reward(outcome.released, cfg),
        "r_roll": angle_term(outcome.theta_roll, cfg.theta_bar_roll, "theta_roll"),
        "r_yaw": angle_term(outcome.theta_yaw, cfg.theta_bar_yaw, "theta_yaw"),
        "r_x": distance_term(outcome.d_x, cfg.d_x_l, cfg.d_x_h, "d_x"),
        "r_y": distance_term(outcome.d_y, cfg.d_y_l, cfg.d_y_h, "d_y"),
        "r_z": height_term(outcome.d_z, cfg.d_bar_z),
        "r_collision": collision_term(outcome.neighbour_contacts, outcome.wall_contacts),
        "r_opening": opening_term(outcome.finger_contact),
    }
    if cfg.mode == "prior":
        reward = terms["r_tr"] + terms["r_collision"] + terms["r_opening"] + terms["r_z"]
    else:
        # Eq. 2 sums every term, also on a release failure: the landing terms of a box that
        # was dropped are then near 0 (far away) or -1 (fell off), as in the paper.
        reward = (
            terms["r_tr"]
            + cfg.alpha * (terms["r_roll"] + terms["r_yaw"])
            + cfg.beta * (terms["r_x"] + terms["r_y"] + terms["r_z"])
        )
    terms["reward"] = reward
    return terms


def prior_reward(outcome: TossOutcome, cfg: RewardConfig = DEFAULT_REWARD) -> float:
    """Prior-knowledge reward: ``R_tr + r_collision + r_opening + r_z``.

    The paper only says this stage rewards "avoiding collisions with the objects around the
    placement area and a suitable gripper opening width at release". Our reading:

    - collisions are scored per touched body around the slot (neighbour boxes and container
      walls): ``r_collision = 1 - min(neighbour_contacts + wall_contacts, 4) / 4``;
    - the opening width is judged by its effect: ``r_opening = 1`` when the box left the
      fingers without touching them after release (wide enough), else 0;
    - ``r_z`` (eq. 5) keeps the box on the shelf, so that flying clear of everything is not
      the easy way to avoid collisions.

    ``alpha`` and ``beta`` do not apply. Independent of ``cfg.mode``.
    """
    return (
        release_reward(outcome.released, cfg)
        + collision_term(outcome.neighbour_contacts, outcome.wall_contacts)
        + opening_term(outcome.finger_contact)
        + height_term(outcome.d_z, cfg.d_bar_z)
    )


def toss_reward(outcome: TossOutcome, cfg: RewardConfig = DEFAULT_REWARD) -> float:
    """Immediate reward of one toss: eq. 2 in mode ``"main"``, :func:`prior_reward` in ``"prior"``.

    :param outcome: what the simulator measured
    :param cfg: reward parameters (the paper's by default)
    """
    return reward_terms(outcome, cfg)["reward"]


def main_rewards(
    released: np.ndarray,
    d_x: np.ndarray,
    d_y: np.ndarray,
    d_z: np.ndarray,
    theta_roll: np.ndarray,
    theta_yaw: np.ndarray,
    cfg: RewardConfig = DEFAULT_REWARD,
) -> np.ndarray:
    """Eq. 2 for many landings at once, with no contacts (what relabelled tosses know): the
    same numbers as :func:`reward_terms`, term by term and in the same order, in float64.

    :param released: release success per landing
    :param d_x: landing errors along the toss direction (m); signs are ignored
    :param d_y: lateral landing errors (m); signs are ignored
    :param d_z: landing heights (m)
    :param theta_roll: roll rotations (deg); signs are ignored
    :param theta_yaw: yaw rotations (deg); signs are ignored
    :return: rewards, shape of the inputs
    """
    if cfg.mode != "main":
        raise UsageError(f"main_rewards computes eq. 2, not the {cfg.mode!r} reward")
    arrays = [np.asarray(v, dtype=np.float64) for v in (d_x, d_y, d_z, theta_roll, theta_yaw)]
    if any(np.isnan(v).any() for v in arrays):
        raise UsageError("a landing measurement is nan")
    d_x, d_y, d_z, roll, yaw = arrays
    d_x, d_y, roll, yaw = map(np.abs, (d_x, d_y, roll, yaw))

    def angle(theta: np.ndarray, bar: float) -> np.ndarray:
        return np.where(theta > bar, 0.0, (theta - bar) ** 2 / bar**2)

    def distance(d: np.ndarray, low: float, high: float) -> np.ndarray:
        return np.where(d <= low, 1.0, np.where(d <= high, (high - d) / (high - low), 0.0))

    r_tr = np.where(np.asarray(released, dtype=bool), cfg.r_success, cfg.r_failure)
    r_lr = angle(roll, cfg.theta_bar_roll) + angle(yaw, cfg.theta_bar_yaw)
    r_lp = (
        distance(d_x, cfg.d_x_l, cfg.d_x_h)
        + distance(d_y, cfg.d_y_l, cfg.d_y_h)
        + np.where(d_z < cfg.d_bar_z, -1.0, 0.0)
    )
    return r_tr + cfg.alpha * r_lr + cfg.beta * r_lp
