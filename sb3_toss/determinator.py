"""Task determinator: score every policy pattern on the same simulated outcomes.

The reading of f1, f2 and the policy patterns: docs/design.md, section 4.

Each environment is simulated once with PP and once with PT; a policy pattern then only
chooses, per environment, which of the two outcomes counts. Scoring is pure arithmetic.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, field

from sb3_toss.errors import UsageError
from sb3_toss.patterns import CPattern, parse_cpattern, policy_name


def _number(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise UsageError(f"{name}={value!r} must be a number")
    if math.isnan(value):
        raise UsageError(f"{name}=nan is not a measurement")
    return float(value)


def f1_accuracy(distance: float, spacing: float) -> float:
    """Accuracy of one placed box: 1 at its target, 0 at or beyond ``spacing``, linear between.

    :param distance: horizontal distance of the resting box from its target (m), >= 0
    :param spacing: distance between adjacent slots (m), > 0
    """
    distance, spacing = _number(distance, "distance"), _number(spacing, "spacing")
    if not (spacing > 0.0 and math.isfinite(spacing)):
        raise UsageError(f"spacing={spacing} must be positive and finite")
    if distance < 0.0:
        raise UsageError(f"distance={distance} must not be negative")
    return max(0.0, 1.0 - distance / spacing)


def f2_efficiency(t: float, t_all_pp: float, t_all_pt: float) -> float:
    """Efficiency ``(T_allPP - T) / (T_allPP - T_allPT)`` clipped to [0, 1].

    1 is as fast as all-PT, 0 as slow as all-PP (our reading of the paper, docs/design.md).
    When the two ends coincide there is nothing to gain: 1.0 if ``t <= t_all_pt`` (no slower
    than the common time), else 0.0.

    :param t: task completion time (s)
    :param t_all_pp: completion time with PP everywhere (s)
    :param t_all_pt: completion time with PT everywhere (s)
    """
    t = _number(t, "t")
    t_all_pp, t_all_pt = _number(t_all_pp, "t_all_pp"), _number(t_all_pt, "t_all_pt")
    for name, value in (("t", t), ("t_all_pp", t_all_pp), ("t_all_pt", t_all_pt)):
        if not math.isfinite(value):
            raise UsageError(f"{name}={value} must be finite")
    if t_all_pp == t_all_pt:
        return 1.0 if t <= t_all_pt else 0.0
    return min(1.0, max(0.0, (t_all_pp - t) / (t_all_pp - t_all_pt)))


@dataclass(frozen=True)
class EnvironmentOutcome:
    """One environment simulated once in each mode.

    :param env_id: index of the environment in the evaluation set
    :param cpattern: C-pattern of the target slot (a label is accepted)
    :param pp_distance: distance of the box from its target after PP (m; ``inf`` if lost)
    :param pp_time: arm motion time of the PP task (s)
    :param pt_distance: distance of the box from its target after PT (m; ``inf`` if lost)
    :param pt_time: arm motion time of the PT task (s)
    :param spacing: distance between adjacent slots (m), the ``f1`` scale
    :param pt_repair_time: extra time a policy that tosses here is charged (s), e.g. the PP
        that must follow a failed toss; the all-PT end of ``f2`` stays ``pt_time``
    """

    env_id: int
    cpattern: CPattern
    pp_distance: float
    pp_time: float
    pt_distance: float
    pt_time: float
    spacing: float
    pt_repair_time: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "cpattern", parse_cpattern(self.cpattern))
        for name in ("pp_distance", "pt_distance"):
            value = _number(getattr(self, name), name)
            if value < 0.0:
                raise UsageError(
                    f"{name}={value} of environment {self.env_id} must not be negative"
                )
            object.__setattr__(self, name, value)
        for name in ("pp_time", "pt_time", "spacing", "pt_repair_time"):
            value = _number(getattr(self, name), name)
            if not math.isfinite(value) or value < 0.0:
                raise UsageError(
                    f"{name}={value} of environment {self.env_id} must be finite and >= 0"
                )
            object.__setattr__(self, name, value)
        if self.spacing == 0.0:
            raise UsageError(f"spacing=0.0 of environment {self.env_id} must be positive")


@dataclass(frozen=True)
class PolicyScore:
    """Mean objectives of one policy pattern over the evaluation environments.

    :param index: ``k`` of ``P_k``
    :param name: ``"P{k}"``
    :param f1: mean accuracy
    :param f2: mean efficiency
    :param total: ``f1 + f2``, the quantity maximized
    :param tossed: the C-patterns this policy tosses
    """

    index: int
    name: str
    f1: float
    f2: float
    total: float
    tossed: frozenset[CPattern] = field(default_factory=frozenset)


def score_policy_patterns(
    outcomes: Sequence[EnvironmentOutcome], policies: Sequence[frozenset[CPattern]]
) -> list[PolicyScore]:
    """Score every policy pattern from the same outcomes.

    Per environment the PT outcome counts if the policy tosses the environment's C-pattern,
    else the PP outcome; ``f1`` and ``f2`` (against that environment's own PP and PT times)
    are averaged over the environments.

    :param outcomes: one :class:`EnvironmentOutcome` per environment
    :param policies: the tossed C-patterns of ``P0, P1, ...`` (see ``policy_patterns``)
    :return: one :class:`PolicyScore` per policy, in order
    """
    if not outcomes:
        raise UsageError("no environment outcomes to score")
    if not policies:
        raise UsageError("no policy patterns to score")
    scores = []
    for index, tossed in enumerate(policies):
        f1_sum = f2_sum = 0.0
        for env in outcomes:
            if env.cpattern in tossed:
                distance, time = env.pt_distance, env.pt_time + env.pt_repair_time
            else:
                distance, time = env.pp_distance, env.pp_time
            f1_sum += f1_accuracy(distance, env.spacing)
            f2_sum += f2_efficiency(time, env.pp_time, env.pt_time)
        f1, f2 = f1_sum / len(outcomes), f2_sum / len(outcomes)
        scores.append(PolicyScore(index, policy_name(index), f1, f2, f1 + f2, frozenset(tossed)))
    return scores


def best_policy(scores: Sequence[PolicyScore]) -> PolicyScore:
    """Policy with the highest ``f1 + f2``; among equal totals the lowest index.

    The lower index tosses fewer C-patterns, so an equal score is kept with fewer risky
    tosses (equal totals typically mean the extra ranks occur in no environment).
    """
    if not scores:
        raise UsageError("no policy scores to choose from")
    return min(scores, key=lambda s: (-s.total, s.index))
