"""Optuna tuning of the toss reward: objective, fixed evaluation set, studies.

``sb3-toss tune`` is the command line of this package; see :mod:`sb3_toss.tuning.study`.
Nothing heavy is imported here (the objective pulls in torch and pybullet when it runs).
"""

from sb3_toss.tuning.evaluation import EvalCase, EvalResult, Evaluator, make_cases
from sb3_toss.tuning.objective import (
    ObjectiveSettings,
    TossObjective,
    config_from_params,
    paper_params,
    reward_from_params,
    sample_params,
)

__all__ = [
    "EvalCase",
    "EvalResult",
    "Evaluator",
    "ObjectiveSettings",
    "TossObjective",
    "config_from_params",
    "make_cases",
    "paper_params",
    "reward_from_params",
    "sample_params",
]
