"""The Optuna objective: train a BranchingDQN with sampled reward parameters, score the toss.

Sampled (paper defaults in brackets): ``alpha`` [1], ``beta`` [1] (log-uniform 0.1-10),
``theta_bar_roll`` [360] (90-720 deg), ``theta_bar_yaw`` [180] (45-360 deg), ``d_x_l``
[0.03] and ``d_y_l`` [0.03] (0.005-0.06 m), and the widths of the two ramps, ``d_x_gap``
[0.12] (0.01-0.25 m) and ``d_y_gap`` [0.03] (0.01-0.12 m): ``d_x_h = d_x_l + d_x_gap`` and
``d_y_h = d_y_l + d_y_gap``, so every sampled configuration has each low below its high by
construction. Optionally (``tune_lr_gamma``) ``learning_rate`` [1e-3] (log 1e-4-1e-2) and
``gamma`` [0.8] (0-0.99).

The score is the mean ``f1`` of the trained model on the fixed evaluation set of
:mod:`sb3_toss.tuning.evaluation` (never the reward, which the parameters change). During
the main stage the model is evaluated every ``eval_every`` tosses; the score goes to
``trial.report`` so that the pruner can stop a bad trial early.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from sb3_toss.reward import RewardConfig
from sb3_toss.training import PAPER_LEARNER, TrainConfig

from .evaluation import DEFAULT_CASES, DEFAULT_EVAL_SEED, Evaluator

# name -> (low, high, log)
REWARD_SPACE: dict[str, tuple[float, float, bool]] = {
    "alpha": (0.1, 10.0, True),
    "beta": (0.1, 10.0, True),
    "theta_bar_roll": (90.0, 720.0, False),
    "theta_bar_yaw": (45.0, 360.0, False),
    "d_x_l": (0.005, 0.06, False),
    "d_x_gap": (0.01, 0.25, False),
    "d_y_l": (0.005, 0.06, False),
    "d_y_gap": (0.01, 0.12, False),
}
LR_GAMMA_SPACE: dict[str, tuple[float, float, bool]] = {
    "learning_rate": (1e-4, 1e-2, True),
    "gamma": (0.0, 0.99, False),
}


def paper_params(tune_lr_gamma: bool = False) -> dict[str, float]:
    """The paper's values in the sampled parameterisation (for ``study.enqueue_trial``)."""
    r = RewardConfig()
    params = {
        "alpha": r.alpha,
        "beta": r.beta,
        "theta_bar_roll": r.theta_bar_roll,
        "theta_bar_yaw": r.theta_bar_yaw,
        "d_x_l": r.d_x_l,
        "d_x_gap": r.d_x_h - r.d_x_l,
        "d_y_l": r.d_y_l,
        "d_y_gap": r.d_y_h - r.d_y_l,
    }
    if tune_lr_gamma:
        params.update(learning_rate=TrainConfig().learning_rate, gamma=PAPER_LEARNER["gamma"])
    return params


def sample_params(trial, tune_lr_gamma: bool = False) -> dict[str, float]:
    """Draw one configuration from ``trial`` (any Optuna trial, ``FixedTrial`` included)."""
    space = dict(REWARD_SPACE)
    if tune_lr_gamma:
        space.update(LR_GAMMA_SPACE)
    return {
        name: float(trial.suggest_float(name, low, high, log=log))
        for name, (low, high, log) in space.items()
    }


def reward_from_params(params: dict[str, Any], base: RewardConfig | None = None) -> RewardConfig:
    """The :class:`RewardConfig` of a sampled configuration (ramp widths -> high ends)."""
    base = base or RewardConfig()
    changes = {k: float(params[k]) for k in REWARD_SPACE if k in params and not k.endswith("gap")}
    d_x_l = changes.get("d_x_l", base.d_x_l)
    d_y_l = changes.get("d_y_l", base.d_y_l)
    if "d_x_gap" in params:
        changes["d_x_h"] = d_x_l + float(params["d_x_gap"])
    if "d_y_gap" in params:
        changes["d_y_h"] = d_y_l + float(params["d_y_gap"])
    return base.replace(**changes)


def config_from_params(params: dict[str, Any], base: TrainConfig) -> TrainConfig:
    """``base`` with the sampled reward (and learning rate, gamma when they were tuned)."""
    changes: dict[str, Any] = {"reward": reward_from_params(params, base.reward)}
    for name in LR_GAMMA_SPACE:
        if name in params:
            changes[name] = float(params[name])
    return replace(base, **changes)


@dataclass
class ObjectiveSettings:
    """What a trial trains and how it is scored.

    :param base: training configuration the sampled values are put into (the budget)
    :param study_dir: folder of the study; trial runs go to ``study_dir/trials/<number>``
    :param tune_lr_gamma: also sample the learning rate and gamma
    :param eval_every: main-stage tosses between intermediate evaluations (0: only at the end)
    :param n_eval_cases: size of the evaluation set
    :param eval_seed: seed of the evaluation set
    """

    base: TrainConfig
    study_dir: str
    tune_lr_gamma: bool = False
    eval_every: int = 0
    n_eval_cases: int = DEFAULT_CASES
    eval_seed: int = DEFAULT_EVAL_SEED


def default_eval_every(base: TrainConfig, n_reports: int = 4) -> int:
    """About ``n_reports`` evaluations over the main stage, at episode boundaries."""
    episodes = max(1, base.episodes // n_reports)
    return episodes * base.episode_length


def _pruning_callback(trial, evaluator: Evaluator, every: int):
    from stable_baselines3.common.callbacks import BaseCallback

    class TrialEvalCallback(BaseCallback):
        """Evaluates every ``every`` tosses, reports to the trial, stops when it is pruned."""

        def __init__(self) -> None:
            super().__init__()
            self.last_step = 0
            self.last_result = None
            self.pruned = False

        def _on_step(self) -> bool:
            if self.num_timesteps - self.last_step < every:
                return True
            self.last_step = self.num_timesteps
            self.last_result = evaluator.evaluate(self.model)
            trial.report(self.last_result.f1, self.num_timesteps)
            if trial.should_prune():
                self.pruned = True
                return False  # stops learn(); the objective raises TrialPruned after it
            return True

    return TrialEvalCallback()


class TossObjective:
    """``objective(trial) -> mean f1`` on the evaluation set; picklable (for worker processes).

    :param settings: see :class:`ObjectiveSettings`
    """

    def __init__(self, settings: ObjectiveSettings) -> None:
        self.settings = settings
        self._evaluator: Evaluator | None = None

    @property
    def evaluator(self) -> Evaluator:
        if self._evaluator is None:
            s = self.settings
            self._evaluator = Evaluator.for_config(s.base, s.n_eval_cases, s.eval_seed)
        return self._evaluator

    def __getstate__(self) -> dict[str, Any]:
        return {"settings": self.settings, "_evaluator": None}

    def __call__(self, trial) -> float:
        import optuna

        from sb3_toss.training import train

        s = self.settings
        params = sample_params(trial, s.tune_lr_gamma)
        config = config_from_params(params, s.base)
        run_dir = Path(s.study_dir) / "trials" / f"{trial.number:05d}"
        trial.set_user_attr("d_x_h", config.reward.d_x_h)
        trial.set_user_attr("d_y_h", config.reward.d_y_h)
        trial.set_user_attr("run_dir", str(run_dir))
        trial.set_user_attr("host", socket.gethostname())
        evaluator = self.evaluator
        callbacks = []

        def factory(stage: str) -> list:
            if stage != "main" or s.eval_every <= 0:
                return []
            cb = _pruning_callback(trial, evaluator, s.eval_every)
            callbacks.append(cb)
            return [cb]

        model = train(config, run_dir, progress_bar=False, callback_factory=factory)
        cb = callbacks[-1] if callbacks else None
        if cb is not None and cb.pruned:
            result = cb.last_result
            trial.set_user_attr("success_rate", result.success_rate)
            trial.set_user_attr("release_rate", result.release_rate)
            raise optuna.TrialPruned(f"pruned at main-stage toss {cb.last_step}")
        total = config.stage_timesteps("main")
        if cb is not None and cb.last_result is not None and cb.last_step >= total:
            result = cb.last_result  # the last intermediate evaluation was at the end
        else:
            result = evaluator.evaluate(model)
        trial.set_user_attr("success_rate", result.success_rate)
        trial.set_user_attr("release_rate", result.release_rate)
        trial.set_user_attr("n_eval_cases", result.n_cases)
        return result.f1
