"""The distributed path against a real PostgreSQL server (started here, in a temporary folder).

Workers are real processes on one study in a real server; the objective is a cheap real
function (what is under test is the storage, the heartbeats and the retries, not training).
Skipped, with the reason, only where no server can run (no binaries, no psycopg2).
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))
from pg_server import PostgresServer, unavailable  # noqa: E402

HEARTBEAT, GRACE = 1, 3

pytestmark = pytest.mark.skipif(unavailable() is not None, reason=str(unavailable()))


class SleepyQuadratic:
    """``-(x - 1)^2`` after ``sleep`` seconds; leaves a marker file per started trial."""

    def __init__(self, marker_dir: str, sleep: float) -> None:
        self.marker_dir = marker_dir
        self.sleep = sleep

    def __call__(self, trial) -> float:
        x = trial.suggest_float("x", -5.0, 5.0)
        trial.set_user_attr("pid", os.getpid())
        Path(self.marker_dir, f"{os.getpid()}-{trial.number}").touch()
        time.sleep(self.sleep)
        return -((x - 1.0) ** 2)


@pytest.fixture(scope="module")
def pg_url():
    server = PostgresServer()
    try:
        server.start()
    except (RuntimeError, OSError, subprocess.SubprocessError) as exc:
        server.stop()
        pytest.fail(f"could not start PostgreSQL although its binaries are here: {exc}")
    yield server.url
    server.stop()


def _study(url: str, name: str):
    import optuna

    from sb3_toss.tuning.study import open_storage

    storage = open_storage(url, HEARTBEAT, GRACE)
    return optuna.create_study(storage=storage, study_name=name, direction="maximize")


def _spec(url: str, name: str, n_trials: int):
    from sb3_toss.tuning.study import WorkerSpec

    return WorkerSpec(
        storage_url=url,
        study_name=name,
        n_trials=n_trials,
        sampler_seed=0,
        pruner="none",
        heartbeat_interval=HEARTBEAT,
        grace_period=GRACE,
        torch_threads=1,
        poll_interval=0.5,
        gc_after_trial=False,
    )


def _states(study) -> dict[str, int]:
    from sb3_toss.tuning.study import trial_counts

    return trial_counts(study)


def test_two_workers_finish_all_trials(pg_url, tmp_path):
    from sb3_toss.tuning.study import run_workers

    study = _study(pg_url, "two-workers")
    run_workers(_spec(pg_url, "two-workers", 6), SleepyQuadratic(str(tmp_path), 0.3), n_jobs=2)
    counts = _states(study)
    assert counts.get("COMPLETE", 0) >= 6
    assert counts.get("RUNNING", 0) == 0 and counts.get("WAITING", 0) == 0
    pids = {t.user_attrs["pid"] for t in study.trials}
    assert len(pids) == 2, "both worker processes ran trials"
    assert os.getpid() not in pids


def test_killed_worker_trial_is_failed_then_retried(pg_url, tmp_path):
    from optuna.trial import TrialState

    from sb3_toss.tuning.study import _worker_entry

    name = "killed-worker"
    study = _study(pg_url, name)
    n_trials = 5
    objective = SleepyQuadratic(str(tmp_path), 1.0)
    ctx = multiprocessing.get_context("spawn")
    victim, survivor = (
        ctx.Process(target=_worker_entry, args=(_spec(pg_url, name, n_trials), objective, i))
        for i in range(2)
    )
    victim.start()
    survivor.start()
    try:
        # Kill the victim in the middle of its second trial (its first one has finished).
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob(f"{victim.pid}-*"))) < 2:
            assert time.monotonic() < deadline, "the victim never started a second trial"
            assert victim.is_alive()
            time.sleep(0.05)
        time.sleep(0.3)
        victim.kill()  # SIGKILL: no chance to mark its trial
        victim.join(10)
        killed = max(int(p.name.split("-")[1]) for p in tmp_path.glob(f"{victim.pid}-*"))
        finished_before = {
            t.number
            for t in study.get_trials(deepcopy=False)
            if t.state in (TrialState.COMPLETE, TrialState.PRUNED)
        }
        survivor.join(120)
        assert survivor.exitcode == 0
    finally:
        for p in (victim, survivor):
            if p.is_alive():
                p.kill()
    trials = {t.number: t for t in study.get_trials()}
    assert trials[killed].state == TrialState.FAIL
    retries = [t for t in trials.values() if t.system_attrs.get("failed_trial") == killed]
    assert len(retries) == 1
    retry = retries[0]
    assert retry.state == TrialState.COMPLETE
    assert retry.params == trials[killed].params
    assert retry.user_attrs["pid"] == survivor.pid
    for number in finished_before:
        assert trials[number].state == TrialState.COMPLETE, "a finished trial was lost"
    counts = _states(study)
    assert counts.get("COMPLETE", 0) >= n_trials
    assert counts.get("RUNNING", 0) == 0 and counts.get("WAITING", 0) == 0


@pytest.mark.slow
def test_cli_best_on_postgres(pg_url, tmp_path):
    import optuna

    from sb3_toss.tuning.objective import paper_params

    study = _study(pg_url, "cli-best")
    distributions = {
        k: optuna.distributions.FloatDistribution(0.001, 1000.0) for k in paper_params()
    }
    study.add_trial(
        optuna.trial.create_trial(params=paper_params(), distributions=distributions, value=0.5)
    )
    out = tmp_path / "best.json"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    ok = subprocess.run(
        [sys.executable, "-m", "sb3_toss.cli", "tune", "--best", "--storage", pg_url,
         "--study-name", "cli-best", "--study-dir", str(tmp_path), "--output", str(out)],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert ok.returncode == 0, ok.stderr
    from sb3_toss.training import TrainConfig

    assert TrainConfig.load(out).reward.d_x_h == pytest.approx(0.15)
    bad = subprocess.run(
        [sys.executable, "-m", "sb3_toss.cli", "tune", "--best", "--storage", pg_url,
         "--study-name", "no-such-study", "--study-dir", str(tmp_path)],
        capture_output=True, text=True, env=env, timeout=120,
    )  # fmt: skip
    assert bad.returncode == 2
    assert len(bad.stderr.strip().splitlines()) == 1
    assert "no study named 'no-such-study'" in bad.stderr
