"""rl-baselines3-zoo runs BranchingDQN on Toss-v0: train, enjoy (--load-best), record_video."""

import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow


def zoo(*args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "sb3_toss.zoo", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=600,
    )


def test_zoo_train_enjoy_and_record_video(tmp_path):
    common = ["--algo", "bdqn", "--env", "sb3_toss/Toss-v0"]
    out = zoo(
        "train", *common, "-n", "120", "--log-folder", "logs", "--eval-freq", "60",
        "--eval-episodes", "1", "-params", "learning_starts:30", "--seed", "0",
        cwd=tmp_path,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    run = tmp_path / "logs" / "bdqn" / "sb3_toss-Toss-v0_1"
    assert (run / "sb3_toss-Toss-v0.zip").exists() and (run / "best_model.zip").exists()
    assert "success_rate" in out.stdout  # eval/success_rate, from info["is_success"]

    out = zoo(
        "enjoy", *common, "-f", "logs", "-n", "30", "--no-render", "--load-best", cwd=tmp_path
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "Mean episode length: 30.00" in out.stdout

    out = zoo("record_video", *common, "-f", "logs", "-n", "3", "-o", "videos", cwd=tmp_path)
    assert out.returncode == 0, out.stderr[-2000:]
    assert list((tmp_path / "videos").glob("*.mp4"))


def test_zoo_tells_what_it_runs():
    out = subprocess.run(
        [sys.executable, "-m", "sb3_toss.zoo", "plot"], capture_output=True, text=True
    )
    assert out.returncode != 0 and "train,enjoy,record_video" in out.stderr
