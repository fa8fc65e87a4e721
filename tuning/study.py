"""Studies: storage, sampler, pruner, workers, results.

A study lives in a storage (by default ``sqlite:///<study_dir>/study.db``; any SQLAlchemy URL
such as ``postgresql://user:pw@host/db`` lets workers on many machines share it). Storages
get heartbeats: a worker records one every ``heartbeat_interval`` seconds while it runs a
trial; a trial whose last heartbeat is older than ``grace_period`` (its worker was killed)
is marked failed by the next worker that looks, and re-queued with the same parameters
(``max_retry`` times).

``n_trials`` is the study's target of finished (complete or pruned) trials, not a count per
call: a study that stopped after 12 of 20 trials runs the 8 left when started again, and
workers on several machines stop together when the study has its trials. A worker leaves
only when nothing is left to run: no trial waiting, and no trial of another worker still
running (a dead worker's trial comes back as a retry once its heartbeat is stale).

What a study trains (the base :class:`~sb3_toss.training.TrainConfig`, the evaluation set,
whether learning rate and gamma are tuned) is stored in the study itself, so a worker that
joins from another machine needs only the storage URL and the study name.
"""

from __future__ import annotations

import multiprocessing
import os
import re
import time
import warnings
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from sb3_toss.errors import UsageError, first_line
from sb3_toss.training import TrainConfig

from .objective import ObjectiveSettings, config_from_params

STUDY_ROOT = "studies"
DEFAULT_HEARTBEAT = 30
DEFAULT_GRACE = 90
DEFAULT_MAX_RETRY = 3
PRUNERS = ("median", "none")
# Budget fields that --best resets to the paper's protocol (a study trains tiny budgets).
BUDGET_FIELDS = (
    "episodes",
    "prior_episodes",
    "episode_length",
    "learning_starts",
    "checkpoint_every",
)
_SETTINGS_ATTR = "sb3_toss_settings"


def _quiet_optuna_warnings() -> None:
    import optuna

    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", category=FutureWarning, module="optuna")


def default_study_dir(study_name: str) -> Path:
    return Path(STUDY_ROOT) / study_name


def default_storage_url(study_dir: str | Path) -> str:
    """The embedded default: an SQLite file in the study folder."""
    return f"sqlite:///{Path(study_dir).resolve() / 'study.db'}"


def safe_url(url: str) -> str:
    """The URL with its password hidden (for messages)."""
    try:
        from sqlalchemy.engine import make_url

        return make_url(url).render_as_string(hide_password=True)
    except Exception:
        # Malformed: hide whatever stands between a colon and an @, which is where a
        # password would be.
        return re.sub(r"(?<=:)[^:/@]+(?=@)", "***", url)


def open_storage(
    url: str,
    heartbeat_interval: int = DEFAULT_HEARTBEAT,
    grace_period: int = DEFAULT_GRACE,
    max_retry: int | None = DEFAULT_MAX_RETRY,
):
    """An :class:`optuna.storages.RDBStorage` with heartbeats and retries of stale trials.

    A URL that is malformed, names an unknown database kind, or cannot be connected to is a
    ``ValueError`` with a one-line message.

    :param url: SQLAlchemy URL (``sqlite:///path``, ``postgresql://user:pw@host:port/db``)
    :param heartbeat_interval: seconds between heartbeats of a running trial
    :param grace_period: seconds without a heartbeat after which a trial is stale
    :param max_retry: how many times a stale trial is re-queued (None: always)
    """
    import optuna
    from sqlalchemy.engine import make_url
    from sqlalchemy.exc import ArgumentError

    _quiet_optuna_warnings()
    if int(heartbeat_interval) < 1:
        raise UsageError(f"heartbeat interval {heartbeat_interval} must be at least 1 s")
    if int(grace_period) <= int(heartbeat_interval):
        raise UsageError(
            f"grace period {grace_period} s must be longer than the heartbeat interval "
            f"{heartbeat_interval} s"
        )
    try:
        parsed = make_url(url)
    except ArgumentError:
        raise UsageError(
            f"storage '{safe_url(url)}' is not a database URL (expected e.g. sqlite:///study.db or "
            "postgresql://user:password@host:5432/db)"
        ) from None
    shown = parsed.render_as_string(hide_password=True)
    if parsed.drivername == "postgresql":
        # SQLAlchemy 2.1 reads a bare postgresql:// as psycopg (3); sb3-toss[postgres]
        # installs psycopg2. Use whichever is there.
        driver = _postgres_driver()
        if driver is None:
            raise UsageError(
                f"storage '{shown}' needs a PostgreSQL driver: "
                "pip install 'sb3-toss[postgres]' (psycopg2-binary)"
            )
        parsed = parsed.set(drivername=f"postgresql+{driver}")
        url = parsed.render_as_string(hide_password=False)
    engine_kwargs: dict[str, Any] = {}
    if parsed.get_backend_name() == "sqlite":
        database = parsed.database
        if database and database != ":memory:":
            Path(database).parent.mkdir(parents=True, exist_ok=True)
        engine_kwargs["connect_args"] = {"timeout": 60}  # several worker processes
    else:
        engine_kwargs["pool_pre_ping"] = True  # survive a server restart between trials
    retry_cls = getattr(optuna.storages, "RetryHeartbeatStaleTrialCallback", None)
    if retry_cls is not None:
        callback_kw = {"heartbeat_stale_trial_callback": retry_cls(max_retry=max_retry)}
    else:  # Optuna < 4.9
        callback_kw = {
            "failed_trial_callback": optuna.storages.RetryFailedTrialCallback(max_retry=max_retry)
        }
    try:
        return optuna.storages.RDBStorage(
            url,
            engine_kwargs=engine_kwargs,
            heartbeat_interval=int(heartbeat_interval),
            grace_period=int(grace_period),
            **callback_kw,
        )
    except Exception as exc:
        kind = type(exc).__name__
        if kind == "NoSuchModuleError":
            raise UsageError(
                f"storage '{shown}': unknown database kind '{parsed.drivername}' "
                "(use sqlite:/// or postgresql://)"
            ) from None
        raise UsageError(f"cannot open storage '{shown}': {first_line(exc)}") from None


def _postgres_driver() -> str | None:
    import importlib.util

    for module, driver in (("psycopg2", "psycopg2"), ("psycopg", "psycopg")):
        if importlib.util.find_spec(module) is not None:
            return driver
    return None


def make_sampler(seed: int | None = None):
    """TPE with the constant liar (workers in parallel avoid each other's pending points)."""
    import optuna

    _quiet_optuna_warnings()
    return optuna.samplers.TPESampler(seed=seed, constant_liar=True)


def make_pruner(kind: str = "median", n_startup_trials: int = 5, n_warmup_steps: int = 0):
    """``"median"``: prune a trial whose score is below the median of earlier trials at the
    same step (after ``n_startup_trials`` trials); ``"none"``: never prune."""
    import optuna

    if kind == "median":
        return optuna.pruners.MedianPruner(
            n_startup_trials=n_startup_trials, n_warmup_steps=n_warmup_steps
        )
    if kind == "none":
        return optuna.pruners.NopPruner()
    raise UsageError(f"unknown pruner '{kind}': expected one of {', '.join(PRUNERS)}")


# ------------------------------------------------------------------------------- settings


def settings_to_attr(settings: ObjectiveSettings) -> dict[str, Any]:
    data = asdict(settings)
    data["base"] = settings.base.to_dict()
    data.pop("study_dir")  # local to each machine
    return data


def settings_from_attr(data: dict[str, Any], study_dir: str | Path) -> ObjectiveSettings:
    data = dict(data)
    data["base"] = TrainConfig.from_dict(data["base"])
    return ObjectiveSettings(study_dir=str(study_dir), **data)


def study_exists(storage, study_name: str) -> bool:
    import optuna

    return any(s.study_name == study_name for s in optuna.get_all_study_summaries(storage))


def create_or_load_study(
    storage,
    study_name: str,
    settings: ObjectiveSettings,
    explicit: dict[str, Any] | None = None,
    sampler=None,
    pruner=None,
    enqueue_paper: bool = True,
):
    """Create the study, or load it and check that what it trains has not changed.

    :param storage: from :func:`open_storage`
    :param study_name: name of the study in the storage
    :param settings: what trials train (used when the study is new)
    :param explicit: the settings the user gave explicitly; on an existing study they must
        agree with the stored ones
    :param enqueue_paper: a new study's first trial uses the paper's parameters (the
        reference the tuned ones are compared with)
    :return: ``(study, settings)``; the stored settings for an existing study
    """
    import optuna

    from .objective import paper_params

    _quiet_optuna_warnings()
    existed = study_exists(storage, study_name)
    study = optuna.create_study(
        storage=storage,
        study_name=study_name,
        direction="maximize",
        sampler=sampler,
        pruner=pruner,
        load_if_exists=True,
    )
    stored = study.user_attrs.get(_SETTINGS_ATTR)
    if stored is None:
        study.set_user_attr(_SETTINGS_ATTR, settings_to_attr(settings))
        if enqueue_paper and not existed:
            study.enqueue_trial(
                paper_params(settings.tune_lr_gamma), user_attrs={"paper_defaults": True}
            )
        return study, settings
    loaded = settings_from_attr(stored, settings.study_dir)
    for key, value in (explicit or {}).items():
        have = _setting_value(loaded, key)
        if have != value:
            raise UsageError(
                f"study '{study_name}' was created with {key}={have!r}, not {value!r}: "
                "drop the option to join it, or choose a new --study-name"
            )
    return study, loaded


def _setting_value(settings: ObjectiveSettings, key: str) -> Any:
    if hasattr(settings.base, key) and not hasattr(settings, key):
        return getattr(settings.base, key)
    return getattr(settings, key)


def load_study(storage, study_name: str):
    """An existing study; an unknown name is a ``ValueError`` listing the known ones."""
    import optuna

    _quiet_optuna_warnings()
    names = [s.study_name for s in optuna.get_all_study_summaries(storage)]
    if study_name not in names:
        known = ", ".join(names) if names else "none"
        raise UsageError(f"no study named '{study_name}' in this storage (studies there: {known})")
    return optuna.load_study(study_name=study_name, storage=storage)


# -------------------------------------------------------------------------------- workers


@dataclass(frozen=True)
class WorkerSpec:
    """How a worker process reaches and runs the study (all picklable)."""

    storage_url: str
    study_name: str
    n_trials: int
    sampler_seed: int | None = None
    pruner: str = "median"
    n_startup_trials: int = 5
    heartbeat_interval: int = DEFAULT_HEARTBEAT
    grace_period: int = DEFAULT_GRACE
    max_retry: int | None = DEFAULT_MAX_RETRY
    torch_threads: int | None = None
    poll_interval: float | None = None
    gc_after_trial: bool = True


def trial_counts(study) -> dict[str, int]:
    """Number of trials per state name (``COMPLETE``, ``PRUNED``, ``RUNNING``...)."""
    counts: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        counts[t.state.name] = counts.get(t.state.name, 0) + 1
    return counts


def n_finished(counts: dict[str, int]) -> int:
    return counts.get("COMPLETE", 0) + counts.get("PRUNED", 0)


def run_worker(spec: WorkerSpec, objective, worker_index: int = 0) -> int:
    """Run trials until the study has ``spec.n_trials`` finished ones; returns how many ran.

    Retries of stale trials (and enqueued trials) run first. A worker starts a new trial
    only while finished + running trials are fewer than the target; otherwise it waits for
    the running ones (polling, failing stale ones so that their retries come back).
    """
    import optuna

    _quiet_optuna_warnings()
    if spec.torch_threads:
        import torch

        torch.set_num_threads(spec.torch_threads)
    storage = open_storage(
        spec.storage_url, spec.heartbeat_interval, spec.grace_period, spec.max_retry
    )
    seed = None if spec.sampler_seed is None else spec.sampler_seed + worker_index
    study = optuna.load_study(
        study_name=spec.study_name,
        storage=storage,
        sampler=make_sampler(seed),
        pruner=make_pruner(spec.pruner, spec.n_startup_trials),
    )
    poll = spec.poll_interval or min(float(spec.heartbeat_interval), 5.0)
    ran = 0
    while True:
        counts = trial_counts(study)
        running = counts.get("RUNNING", 0)
        if counts.get("WAITING", 0) > 0 or n_finished(counts) + running < spec.n_trials:
            study.optimize(objective, n_trials=1, gc_after_trial=spec.gc_after_trial)
            ran += 1
            continue
        if running == 0:
            return ran
        # Other workers' trials are running: wait until they finish, or until their
        # heartbeat is stale (the worker died) and the trial comes back as a retry.
        time.sleep(poll)
        optuna.storages.fail_stale_trials(study)


def _worker_entry(spec: WorkerSpec, objective, worker_index: int) -> None:
    run_worker(spec, objective, worker_index)


def run_workers(spec: WorkerSpec, objective, n_jobs: int = 1) -> None:
    """``n_jobs`` worker processes on the study (in this process when 1).

    Processes, not threads: each simulator and network trains on its own core. They are
    spawned (not forked), so ``objective`` must be picklable.
    """
    if n_jobs < 1:
        raise UsageError(f"--n-jobs {n_jobs}: must be at least 1")
    if n_jobs == 1:
        run_worker(spec, objective, 0)
        return
    if spec.torch_threads is None:
        spec = replace(spec, torch_threads=max(1, (os.cpu_count() or 1) // n_jobs))
    ctx = multiprocessing.get_context("spawn")
    procs = [
        ctx.Process(target=_worker_entry, args=(spec, objective, i), name=f"tune-worker-{i}")
        for i in range(n_jobs)
    ]
    for p in procs:
        p.start()
    try:
        for p in procs:
            p.join()
    except KeyboardInterrupt:
        for p in procs:
            p.join(timeout=30)
        raise
    bad = [f"{p.name} (exit {p.exitcode})" for p in procs if p.exitcode != 0]
    if bad:
        raise RuntimeError(f"worker(s) failed: {', '.join(bad)}")


# -------------------------------------------------------------------------------- results


def best_config(study) -> tuple[TrainConfig, Any]:
    """The best trial's parameters in the study's base config, with the paper's budget.

    A study trains tiny budgets; the saved config carries the default protocol
    (``episodes``, ``prior_episodes``, ``episode_length``, ``learning_starts``,
    ``checkpoint_every`` of :class:`TrainConfig`), override them on ``sb3-toss train``.

    :return: ``(config, best FrozenTrial)``
    """
    completed = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    if not completed:
        raise UsageError(f"study '{study.study_name}' has no complete trial yet")
    best = study.best_trial
    stored = study.user_attrs.get(_SETTINGS_ATTR)
    base = TrainConfig.from_dict(stored["base"]) if stored else TrainConfig(head="critic")
    defaults = TrainConfig()
    base = replace(base, **{k: getattr(defaults, k) for k in BUDGET_FIELDS})
    return config_from_params(best.params, base), best


def export_results(study, study_dir: str | Path) -> list[Path]:
    """``trials.csv``, ``history.png`` and ``importance.png`` in ``study_dir``.

    The importance plot needs two complete trials; without them it is skipped (and an old
    one removed, so that the folder never shows a stale figure).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization.matplotlib import (
        plot_optimization_history,
        plot_param_importances,
    )

    _quiet_optuna_warnings()
    out = Path(study_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    frame = study.trials_dataframe()
    frame.to_csv(out / "trials.csv", index=False)
    written.append(out / "trials.csv")
    completed = [t for t in study.get_trials(deepcopy=False) if t.state.name == "COMPLETE"]
    if completed:
        ax = plot_optimization_history(study, target_name="mean f1 on the evaluation set")
        ax.figure.savefig(out / "history.png", dpi=120, bbox_inches="tight")
        plt.close(ax.figure)
        written.append(out / "history.png")
    importance = out / "importance.png"
    values = {t.value for t in completed}
    if len(completed) >= 2 and len(values) >= 2:
        try:
            ax = plot_param_importances(study, target_name="mean f1")
            ax.figure.savefig(importance, dpi=120, bbox_inches="tight")
            plt.close(ax.figure)
            written.append(importance)
        except (RuntimeError, ValueError, ZeroDivisionError):
            importance.unlink(missing_ok=True)
    else:
        importance.unlink(missing_ok=True)
    return written


def describe_best(config: TrainConfig, trial) -> str:
    """Human-readable summary of the best trial."""
    r = config.reward
    lines = [
        f"best trial {trial.number}: mean f1 {trial.value:.4f}"
        + (
            f", landing success {trial.user_attrs['success_rate']:.3f}"
            if "success_rate" in trial.user_attrs
            else ""
        ),
    ]
    for name in (
        "alpha",
        "beta",
        "theta_bar_roll",
        "theta_bar_yaw",
        "d_x_l",
        "d_x_h",
        "d_y_l",
        "d_y_h",
    ):
        value = getattr(r, name)
        lines.append(f"  {name:<15} {value:.6g}")
    for name in ("learning_rate", "gamma"):
        if name in trial.params:
            lines.append(f"  {name:<15} {getattr(config, name):.6g}")
    return "\n".join(lines)


def paper_reference(study) -> str | None:
    """One line on the paper's parameters in this study (trial 0 of a new study), if run."""
    for t in study.get_trials(deepcopy=False):
        if t.user_attrs.get("paper_defaults") and t.state.name == "COMPLETE":
            rate = t.user_attrs.get("success_rate")
            extra = f", landing success {rate:.3f}" if rate is not None else ""
            return f"paper's parameters (trial {t.number}): mean f1 {t.value:.4f}{extra}"
    return None
