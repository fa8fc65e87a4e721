"""Tuning: search space, sampler seeding, evaluation set, pruning, studies, ``sb3-toss tune``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import optuna
import pytest
from optuna.trial import TrialState

from sb3_toss.patterns import ALL_CPATTERNS, classify_slot
from sb3_toss.reward import RewardConfig
from sb3_toss.training import TrainConfig
from sb3_toss.tuning.evaluation import Evaluator, make_cases
from sb3_toss.tuning.objective import (
    LR_GAMMA_SPACE,
    REWARD_SPACE,
    ObjectiveSettings,
    TossObjective,
    config_from_params,
    paper_params,
    reward_from_params,
    sample_params,
)
from sb3_toss.tuning.study import (
    WorkerSpec,
    best_config,
    create_or_load_study,
    export_results,
    make_sampler,
    open_storage,
    run_worker,
    trial_counts,
)

optuna.logging.set_verbosity(optuna.logging.WARNING)


# ------------------------------------------------------------------------- search space


@pytest.mark.parametrize("tune_lr_gamma", [False, True])
def test_sampled_configurations_are_always_valid(tune_lr_gamma):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    for _ in range(400):
        trial = study.ask()
        params = sample_params(trial, tune_lr_gamma)
        config = config_from_params(params, TrainConfig())
        r = config.reward
        assert r.d_x_l < r.d_x_h and r.d_y_l < r.d_y_h
        assert r.alpha > 0 and r.beta > 0 and r.theta_bar_roll > 0 and r.theta_bar_yaw > 0
        assert RewardConfig.from_dict(r.to_dict()) == r
        if tune_lr_gamma:
            assert 0 < config.learning_rate < 1 and 0 <= config.gamma <= 1
        study.tell(trial, 0.0)


def test_extreme_corners_of_the_space_are_valid():
    space = {**REWARD_SPACE, **LR_GAMMA_SPACE}
    for pick in (0, 1):
        for lows_high in (0, 1):
            params = {}
            for name, (low, high, _) in space.items():
                if name.endswith("gap"):
                    params[name] = low if pick == 0 else high
                elif name.startswith("d_"):
                    params[name] = high if lows_high else low
                else:
                    params[name] = (low, high)[pick]
            trial = optuna.trial.FixedTrial(params)
            config = config_from_params(sample_params(trial, True), TrainConfig())
            assert config.reward.d_x_l < config.reward.d_x_h
            assert config.reward.d_y_l < config.reward.d_y_h


def test_paper_parameters_map_back_to_the_paper_reward():
    assert reward_from_params(paper_params()) == RewardConfig()
    trial = optuna.trial.FixedTrial(paper_params(True))
    config = config_from_params(sample_params(trial, True), TrainConfig())
    assert config.reward == RewardConfig()
    assert config.learning_rate == 1e-3 and config.gamma == 0.8


def _sampled(seed: int) -> list[dict[str, float]]:
    study = optuna.create_study(direction="maximize", sampler=make_sampler(seed))
    # Past TPE's 10 random start-up trials, so that the model-based part is covered too.
    study.optimize(lambda t: -sum(math.log(v) ** 2 for v in sample_params(t).values()), n_trials=14)
    return [t.params for t in study.trials]


def test_same_sampler_seed_gives_same_parameters():
    first, again, other = _sampled(7), _sampled(7), _sampled(8)
    assert first == again
    assert first != other


# ------------------------------------------------------------------------ evaluation set


def test_evaluation_set_is_fixed_and_covers_every_cpattern():
    from sb3_toss.objects import get_object

    obj = get_object("O1")
    cases = make_cases(obj, 24, seed=3)
    assert cases == make_cases(obj, 24, seed=3)
    assert cases != make_cases(obj, 24, seed=4)
    assert [c.cpattern for c in cases] == [p.name for p in ALL_CPATTERNS] * 2
    for case in cases:
        occ = np.zeros((4, 5), dtype=bool)
        for r, c in case.occupied:
            occ[r, c] = True
        assert classify_slot(occ, *case.slot).name == case.cpattern
    fixed = make_cases(obj, 10, seed=3, fixed_slot=(1, 2))
    assert {c.slot for c in fixed} == {(1, 2)}
    assert {c.cpattern for c in fixed} == {p.name for p in ALL_CPATTERNS if p.n_walls == 0}
    with pytest.raises(ValueError):
        make_cases(obj, 0)


class _FixedAction:
    """A 'model' that always chooses the same toss (the evaluator only needs predict)."""

    def __init__(self, action):
        self.action = np.asarray(action)

    def predict(self, obs, deterministic=True):
        assert deterministic
        return self.action, None


def test_evaluator_is_deterministic_and_scores_in_range():
    evaluator = Evaluator("O1", n_cases=3, seed=0)
    model = _FixedAction([14, 11, 8, 10, 7, 9])
    try:
        first, second = evaluator.evaluate(model), evaluator.evaluate(model)
    finally:
        evaluator.close()
    assert first == second
    assert first.n_cases == 3
    for value in (first.f1, first.success_rate, first.release_rate):
        assert 0.0 <= value <= 1.0


# ---------------------------------------------------------------- objective and pruning


def _tiny_settings(tmp_path: Path, **changes) -> ObjectiveSettings:
    base = TrainConfig(
        episodes=2,
        prior_episodes=0,
        episode_length=3,
        learning_starts=2,
        batch_size=4,
        checkpoint_every=0,
        net_arch=(32, 32),
    )
    settings = dict(base=base, study_dir=str(tmp_path), eval_every=3, n_eval_cases=2)
    settings.update(changes)
    return ObjectiveSettings(**settings)


def test_a_pruned_trial_is_recorded_as_pruned(tmp_path):
    """The real objective; a threshold no score can reach prunes at the first report."""
    storage = open_storage(f"sqlite:///{tmp_path / 'study.db'}", 5, 10)
    study = optuna.create_study(
        storage=storage,
        direction="maximize",
        pruner=optuna.pruners.ThresholdPruner(lower=1.5),
        sampler=make_sampler(0),
    )
    study.optimize(TossObjective(_tiny_settings(tmp_path)), n_trials=1)
    trial = study.trials[0]
    assert trial.state == TrialState.PRUNED
    assert list(trial.intermediate_values) == [3]  # stopped at the first evaluation
    assert 0.0 <= trial.intermediate_values[3] <= 1.0
    assert "success_rate" in trial.user_attrs
    # learn() stopped cleanly: the main stage was cut short, nothing was left as a crash.
    assert not list((Path(trial.user_attrs["run_dir"]) / "checkpoint").glob("*.zip"))


# --------------------------------------------------------------------------- studies


def _quadratic(trial) -> float:
    params = sample_params(trial)
    return -((math.log(params["alpha"])) ** 2)


def test_a_study_resumes_up_to_its_target(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    settings = _tiny_settings(tmp_path)
    study, _ = create_or_load_study(open_storage(url, 5, 10), "s", settings)
    spec = WorkerSpec(
        url,
        "s",
        n_trials=3,
        sampler_seed=0,
        heartbeat_interval=5,
        grace_period=10,
        gc_after_trial=False,
    )
    assert run_worker(spec, _quadratic) == 3
    assert study.trials[0].params == paper_params()  # the paper's values come first
    assert run_worker(spec, _quadratic) == 0  # nothing left
    assert run_worker(WorkerSpec(**{**spec.__dict__, "n_trials": 5}), _quadratic) == 2
    assert trial_counts(study) == {"COMPLETE": 5}


def test_resuming_with_another_budget_is_refused(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    settings = _tiny_settings(tmp_path)
    create_or_load_study(open_storage(url, 5, 10), "s", settings)
    study, loaded = create_or_load_study(open_storage(url, 5, 10), "s", settings, {"episodes": 2})
    assert loaded.base == settings.base
    with pytest.raises(ValueError, match="created with episodes=2"):
        create_or_load_study(open_storage(url, 5, 10), "s", settings, {"episodes": 9})


def test_best_config_and_exports(tmp_path):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    study, _ = create_or_load_study(
        open_storage(url, 5, 10), "s", _tiny_settings(tmp_path), enqueue_paper=False
    )
    with pytest.raises(ValueError, match="no complete trial"):
        best_config(study)
    study.optimize(_quadratic, n_trials=1)
    written = export_results(study, tmp_path)  # one trial: no importance plot, no error
    assert {p.name for p in written} == {"trials.csv", "history.png"}
    study.optimize(_quadratic, n_trials=3)
    written = export_results(study, tmp_path)
    assert {p.name for p in written} == {"trials.csv", "history.png", "importance.png"}
    config, trial = best_config(study)
    assert trial.number == study.best_trial.number
    assert config.reward == reward_from_params(study.best_params)
    assert config.episodes == TrainConfig().episodes  # the paper's budget, not the study's
    assert config.net_arch == (32, 32)  # the rest of the study's base config
    config.save(tmp_path / "best.json")
    assert TrainConfig.load(tmp_path / "best.json") == config


# ----------------------------------------------------------------------------- CLI


def test_cli_best_writes_a_config_train_reads(tmp_path, capsys):
    url = f"sqlite:///{tmp_path / 'study.db'}"
    study, _ = create_or_load_study(
        open_storage(url, 30, 90), "mine", _tiny_settings(tmp_path), enqueue_paper=False
    )
    study.optimize(_quadratic, n_trials=2)
    from sb3_toss.cli import main

    assert main(["tune", "--best", "--study-name", "mine", "--study-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "alpha" in out and "d_x_h" in out
    config = TrainConfig.load(tmp_path / "best_config.json")
    assert config.reward == reward_from_params(study.best_params)
    assert (tmp_path / "trials.csv").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--n-trials", "2", "--storage", "nosuchdb://x"], "unknown database kind 'nosuchdb'"),
        (["--best", "--study-name", "nope"], "no study named 'nope'"),
    ],
)
def test_cli_bad_storage_or_unknown_study_is_one_line_and_exit_2(
    tmp_path, args, message, run_cli, monkeypatch
):
    if "--best" in args:
        open_storage(f"sqlite:///{tmp_path / 'studies' / 'nope' / 'study.db'}", 5, 10)
    monkeypatch.chdir(tmp_path)
    result = run_cli("tune", *args)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert result.stdout == ""


@pytest.mark.parametrize(
    "args, message",
    [
        (["--n-trials", "2", "--storage", "not a url"], "is not a database URL"),
        (["--n-trials", "2", "--storage", "postgresql://u:secret@127.0.0.1:1/db"], "u:***@"),
        (["--n-trials", "0"], "--n-trials 0"),
        (["--n-trials", "2", "--best"], "without --n-trials"),
        ([], "give --n-trials N"),
        (["--n-trials", "2", "--episodes", "0"], "--episodes 0"),
        (["--n-trials", "2", "--object", "O9"], "O9"),
        (["--n-trials", "2", "--grace-period", "5", "--heartbeat-interval", "5"], "longer"),
    ],
)
def test_cli_bad_input_in_process(tmp_path, monkeypatch, capsys, args, message):
    from sb3_toss.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["tune", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert "secret" not in err[0]


@pytest.mark.slow
def test_cli_tune_end_to_end_with_the_real_objective(tmp_path, run_cli):
    """Two trials of real training (1 prior + 2 main episodes of 10 tosses) on SQLite."""
    study_dir = tmp_path / "study"
    result = run_cli("tune",
        "--n-trials", "2", "--episodes", "2", "--prior-episodes", "1", "--episode-length",
        "10", "--eval-cases", "12", "--seed", "0", "--study-dir", str(study_dir),
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    study = optuna.load_study(study_name="toss-O1", storage=f"sqlite:///{study_dir / 'study.db'}")
    assert trial_counts(study) == {"COMPLETE": 2}
    for trial in study.trials:
        assert 0.0 <= trial.value <= 1.0
        assert 0.0 <= trial.user_attrs["success_rate"] <= 1.0
        assert len(trial.intermediate_values) == 2  # after each of the 2 main episodes
        assert (Path(trial.user_attrs["run_dir"]) / "model.zip").exists()
    assert study.trials[0].params == paper_params()
    for name in ("trials.csv", "history.png"):
        assert (study_dir / name).exists()
    # Parameter importance needs two different scores (tiny budgets may tie).
    distinct = len({t.value for t in study.trials}) == 2
    assert (study_dir / "importance.png").exists() == distinct
    best = run_cli("tune", "--best", "--study-dir", str(study_dir))
    assert best.returncode == 0, best.stderr
    assert TrainConfig.load(study_dir / "best_config.json").reward == reward_from_params(
        study.best_params
    )
    again = run_cli(
        "tune", "--n-trials", "2", "--study-dir", str(study_dir)
    )  # already done: resumes, runs 0
    assert again.returncode == 0, again.stderr
    assert trial_counts(study) == {"COMPLETE": 2}
