"""sb3-toss pt-table / evaluate / arrange / render from the command line: bad input gives one
line and exit code 2; a tiny run writes its CSV."""

import pytest


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    """An untrained BranchingDQN on Toss-v0: right spaces, no skill (saves in a second)."""
    from sb3_toss.bdqn import BranchingDQN
    from sb3_toss.envs.toss_env import TossEnv

    env = TossEnv()
    try:
        model = BranchingDQN("MlpPolicy", env, learning_starts=10**6)
        path = tmp_path_factory.mktemp("model") / "o1.zip"
        model.save(path)
    finally:
        env.close()
    return str(path)


@pytest.fixture(scope="module")
def wrong_space_model(tmp_path_factory):
    import gymnasium as gym
    from gymnasium import spaces

    from sb3_toss.bdqn import BranchingDQN

    class Other(gym.Env):
        observation_space = spaces.Box(-1, 1, shape=(3,))
        action_space = spaces.MultiDiscrete([3, 4])

        def reset(self, *, seed=None, options=None):
            return self.observation_space.sample(), {}

        def step(self, action):
            return self.observation_space.sample(), 0.0, False, False, {}

    path = tmp_path_factory.mktemp("other") / "other.zip"
    BranchingDQN("MlpPolicy", Other(), learning_starts=10**6).save(path)
    return str(path)


def assert_one_line_error(result, *fragments):
    assert result.returncode == 2, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    for f in fragments:
        assert f in lines[0]


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["arrange", "--policy", "P12", "--trials", "1"], "P12"),
        (["arrange", "--trials", "0"], "--trials 0"),
        pytest.param(["pt-table", "--trials", "0"], "--trials 0", marks=pytest.mark.slow),
        pytest.param(["evaluate", "--seeds", "0"], "--seeds 0", marks=pytest.mark.slow),
        pytest.param(["pt-table", "--object", "O9", "--trials", "1"], "O9", marks=pytest.mark.slow),
        pytest.param(["evaluate", "--table", "nope.csv"], "nope.csv", marks=pytest.mark.slow),
        pytest.param(["arrange", "--n-jobs", "0"], "--n-jobs", marks=pytest.mark.slow),
    ],
)
def test_bad_input_is_one_line_and_exit_2(model_path, args, fragment, run_cli):
    assert_one_line_error(run_cli(*args, "--model", model_path), fragment)


def test_model_for_another_action_space_is_refused(wrong_space_model, run_cli):
    result = run_cli("evaluate", "--model", wrong_space_model)
    assert_one_line_error(result, "is not Toss-v0")


@pytest.mark.slow
def test_missing_model_file_is_refused(tmp_path, run_cli):
    assert_one_line_error(run_cli("arrange", "--model", str(tmp_path / "none.zip")), "none.zip")


@pytest.mark.slow
def test_not_a_model_file_is_refused(tmp_path, run_cli):
    bogus = tmp_path / "bogus.zip"
    bogus.write_text("not a zip")
    assert_one_line_error(run_cli("pt-table", "--model", str(bogus)), "bogus.zip")


@pytest.mark.slow
def test_no_model_given_is_refused(run_cli):
    assert_one_line_error(run_cli("evaluate"), "--model")


@pytest.mark.slow
def test_pt_table_writes_table_one(model_path, tmp_path, run_cli):
    import pandas as pd

    out = tmp_path / "t1.csv"
    result = run_cli(
        "pt-table", "--model", model_path, "--trials", "1", "--out", str(out), "--no-progress"
    )
    assert result.returncode == 0, result.stderr
    assert "Spearman" in result.stdout
    table = pd.read_csv(out)
    assert len(table) == 12
    assert set(table.columns) >= {"pattern", "rate", "paper"}
    assert table["rate"].between(0, 100).all()


@pytest.mark.slow
def test_evaluate_and_arrange_end_to_end(model_path, tmp_path, run_cli):
    import pandas as pd

    ev = tmp_path / "ev.csv"
    result = run_cli(
        "evaluate",
        "--model",
        model_path,
        "--out",
        str(ev),
        "--plot",
        str(tmp_path / "ev.png"),
        "--no-progress",
    )
    assert result.returncode == 0, result.stderr
    assert "simulations: 96" in result.stdout
    assert len(pd.read_csv(ev)) == 10
    assert (tmp_path / "ev.png").stat().st_size > 0
    arr = tmp_path / "arr.csv"
    result = run_cli(
        "arrange",
        "--model",
        model_path,
        "--compare",
        "P3",
        "P9",
        "--trials",
        "1",
        "--out",
        str(arr),
        "--no-progress",
    )
    assert result.returncode == 0, result.stderr
    trials = pd.read_csv(arr)
    assert trials["policy"].tolist() == ["P3", "P9"]
    # The table shows what the CSV holds: each policy's completion time (and the paper's).
    for row in trials.itertuples():
        assert f"{row.completion_time:.1f}" in result.stdout
    assert "112" in result.stdout and "76" in result.stdout  # the paper's P3 / P9 times
