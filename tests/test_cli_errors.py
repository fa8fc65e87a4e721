"""Bad input to every subcommand: exit code 2, one line on stderr naming the bad value, no
traceback, and nothing written or changed. Models are loaded without unpickling."""

from __future__ import annotations

import base64
import json
import os
import pickle
import zipfile
from pathlib import Path

import pytest

from sb3_toss.training import TrainConfig

CONFIGS = {
    "lr.json": {"learning_rate": "fast"},
    "gamma.json": {"gamma": None},
    "net.json": {"net_arch": 5},
    "reward.json": {"reward": 5},
    "size.json": {"size_mm": [100, 50]},
    "buffer_float.json": {"buffer_size": 1e13},
    "buffer_huge.json": {"buffer_size": 10**13},
    "paper_state.json": {"paper_state": "no"},
    "batch.json": {"batch_size": 1e9},
    "batch_int.json": {"batch_size": 10**9},
    "unknown.json": {"speed": 3},
    "list.json": [1, 2],
    "landing.json": {"head": "landing"},
}


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A folder with everything the bad inputs refer to: a regular file where a folder is
    expected, a garbage .zip, bad configs, a run folder, and a model trained for O2."""
    from sb3_toss.bdqn import BranchingDQN
    from sb3_toss.envs.toss_env import TossEnv
    from sb3_toss.models import TOSS_GRID, TOSS_OBJECT, toss_grid

    root = tmp_path_factory.mktemp("cli")
    (root / "afile").write_text("a regular file\n")
    (root / "bad.zip").write_text("garbage\n")
    for name, content in CONFIGS.items():
        (root / name).write_text(json.dumps(content))
    (root / "run").mkdir()
    TrainConfig(episodes=1).save(root / "run" / "config.json")
    env = TossEnv(object_name="O2")
    model = BranchingDQN("MlpPolicy", env, learning_starts=10**6, buffer_size=10)
    setattr(model, TOSS_OBJECT, {"name": "O2", "size_mm": [65.0, 30.0, 93.0]})
    model.save(root / "o2.zip")
    # The same model recorded as made on a grid 30 degrees wider at each end.
    wide = toss_grid()
    wide["ranges_deg"] = [[lo - 30.0, hi + 30.0] for lo, hi in wide["ranges_deg"]]
    setattr(model, TOSS_GRID, wide)
    model.save(root / "wide.zip")
    # And as made before models recorded their grid (on the first, narrower one).
    delattr(model, TOSS_GRID)
    model.save(root / "old.zip")
    env.close()
    return root


def snapshot(root: Path) -> dict[str, tuple[int, int]]:
    return {
        str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns)
        for p in sorted(root.rglob("*"))
    }


CASES = [
    # train: box sizes the world cannot hold (NaN observations, negative openings before)
    ("train --size 100 50 50", "height_mm=50"),
    ("train --size 100 50 40", "height_mm=40"),
    ("train --size 20 15 50", "depth_mm=15"),
    ("train --size 100 300 60", "depth_mm=300"),
    ("train --size 100 7 60", "depth_mm=7"),
    ("train --size 100 0 50", "--size 0"),
    ("train --size 250 50 100", "width_mm=250"),
    # train: arguments
    ("train --object O9", "O9"),
    ("train --episodes -3", "--episodes -3"),
    ("train --n-envs 0", "--n-envs 0"),
    ("train --seed -1", "--seed -1"),
    ("train --time-budget -5", "--time-budget -5"),
    ("train --time-budget nan", "--time-budget nan"),
    ("train --head deep", "'deep'"),
    ("train --cpattern C9F9M9", "C9F9M9"),
    ("train --paper-state --cpattern C2F2M0", "C2F2M0"),
    ("train --run-dir afile/run", "afile"),
    ("train --run-dir run", "holds a run"),
    ("train --resume nowhere", "nowhere"),
    ("train --resume run --episodes 100", "--episodes"),
    ("train --resume run --object O2", "--object"),
    ("train --resume run --overwrite", "--overwrite"),
    ("train --config missing.json", "missing.json"),
    ("train --set gamma", "'gamma'"),
    ("train --set speed=3", "speed"),
    ("train --set reward.speed=1", "speed"),
    ("train --set gamma=fast", "gamma='fast'"),
    ("train --set action_features=gravity", "action_features='gravity'"),
    ("train --set aimed_search=1", "aimed_search=1"),
    ("train --set local_noise=-2", "local_noise=-2"),
    ("train --set search_candidates=0", "search_candidates=0"),
    ("train --head critic --set aimed_search=false --set aimed_training=true", "aimed_training"),
    ("train --set aimed_search=false", "head='landing' needs aimed_search=True"),
    ("train --eval-freq -1", "--eval-freq -1"),
    ("train --save-freq -1", "--save-freq -1"),
    ("train --tensorboard-log afile/tb", "afile"),
    ("train --resume run --set gamma=0.5", "--set"),
    # train: config files with wrong types or absurd sizes
    ("train --config lr.json", "learning_rate='fast'"),
    ("train --config gamma.json", "gamma=None"),
    ("train --config net.json", "net_arch=5"),
    ("train --config reward.json", "reward=5"),
    ("train --config size.json", "size_mm=[100, 50]"),
    ("train --config buffer_float.json", "buffer_size=10000000000000.0"),
    ("train --config buffer_huge.json", "buffer_size=10000000000000"),
    ("train --config paper_state.json", "paper_state='no'"),
    ("train --config batch.json", "batch_size=1000000000.0"),
    ("train --config batch_int.json", "batch_size=1000000000"),
    ("train --config unknown.json", "speed"),
    ("train --config list.json", "list.json"),
    # demo
    ("demo --out demo.txt", "demo.txt"),
    ("demo --out afile/demo.png", "afile"),
    ("demo --seed -1", "--seed -1"),
    ("demo --tosses 0", "--tosses 0"),
    ("demo --object O9", "O9"),
    ("demo --cpattern C9F9M9", "C9F9M9"),
    # render
    ("render --seed -1", "--seed -1"),
    ("render --out toss.png", "toss.png"),
    ("render --out afile/toss.gif", "afile"),
    ("render --fps 0", "--fps 0"),
    ("render --model missing.zip", "missing.zip"),
    ("render --model bad.zip", "bad.zip"),
    ("render --model o2.zip", "trained for O2"),
    ("render --object O2 --model wide.zip", "action grid [[-220.0, -60.0]"),
    ("render --object O2 --model old.zip", "records no action grid"),
    ("pt-table --models O2=wide.zip --object O2", "not this version's"),
    # pt-table
    ("pt-table --model o2.zip --trials 0", "--trials 0"),
    ("pt-table --model o2.zip --trials 100000000000000000000", "--trials 1000000"),
    ("pt-table --model o2.zip --trials 1e20", "'1e20'"),
    ("pt-table --model o2.zip --out afile/t.csv", "afile"),
    ("pt-table --model o2.zip --out table.txt", "table.txt"),
    ("pt-table --model o2.zip --raw afile/raw.csv", "afile"),
    ("pt-table --model o2.zip", "trained for O2"),
    ("pt-table --model bad.zip", "bad.zip"),
    ("pt-table --model o2.zip --n-jobs 0", "--n-jobs 0"),
    ("pt-table --models O4=o2.zip", "O4"),
    ("pt-table", "--model"),
    # evaluate
    ("evaluate --models O2=o2.zip --object O2 --table bad.zip", "bad.zip"),
    ("evaluate --models O2=o2.zip --object O2 --table nope.csv", "nope.csv"),
    ("evaluate --models O2=o2.zip --object O2 --out afile/e.csv", "afile"),
    ("evaluate --models O2=o2.zip --object O2 --plot e.jpg", "e.jpg"),
    ("evaluate --models O2=o2.zip --object O2 --seeds 0", "--seeds 0"),
    ("evaluate --model o2.zip", "trained for O2"),
    # arrange
    ("arrange --models O2=o2.zip --object O2 --policy P12", "P12"),
    ("arrange --models O2=o2.zip --object O2 --trials 0", "--trials 0"),
    ("arrange --models O2=o2.zip --object O2 --out afile/a.csv", "afile"),
    ("arrange --model missing.zip", "missing.zip"),
    # tune
    ("tune --n-trials 1 --storage postgresql:/user:secret@localhost/db", ":***@localhost"),
    ("tune --n-trials 1 --study-dir afile/study", "afile"),
    ("tune --n-trials 0", "--n-trials 0"),
    ("tune --n-trials 1 --config landing.json", "head='landing' does not learn from the reward"),
    ("tune --best --output afile/best.json", "afile"),
    ("tune", "--n-trials"),
    # export
    ("export missing.zip", "missing.zip"),
    ("export bad.zip", "bad.zip"),
    ("export o2.zip --format onnx --out o2.pt", "o2.pt"),
    ("export o2.zip --format tflite", "'tflite'"),
    ("export o2.zip --out afile/o2.pt", "afile"),
    # reproduce
    ("reproduce --seeds 0", "--seeds 0"),
    ("reproduce --objects U1", "U1"),
    ("reproduce --objects O1 O1", "O1 O1"),
    ("reproduce --objects O9", "O9"),
    ("reproduce --out afile", "afile"),
    ("reproduce --n-envs 0", "--n-envs 0"),
]


@pytest.mark.parametrize(("command", "needle"), CASES, ids=[c for c, _ in CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(
    workdir, run_cli, monkeypatch, command, needle
):
    monkeypatch.chdir(workdir)
    before = snapshot(workdir)
    result = run_cli(*command.split())
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2, result.stderr
    assert len(lines) == 1 and needle in lines[0], result.stderr
    assert "Traceback" not in result.stderr and "secret" not in result.stderr
    assert snapshot(workdir) == before


# --------------------------------------------------------------------------- untrusted models


class _Payload:
    """Unpickling this creates a file: what a crafted model would run."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _poisoned(source: Path, target: Path, marker: Path, entry: str) -> None:
    """A copy of ``source`` with a payload in ``entry``: the data file's pickled policy
    class (``"data"``) or the weights (``"policy.pth"``)."""
    payload = pickle.dumps(_Payload(marker))
    with zipfile.ZipFile(source) as src, zipfile.ZipFile(target, "w") as dst:
        for name in src.namelist():
            content = src.read(name)
            if name == entry == "data":
                data = json.loads(content)
                data["policy_class"][":serialized:"] = base64.b64encode(payload).decode()
                content = json.dumps(data).encode()
            elif name == entry:
                content = payload
            dst.writestr(name, content)


def test_a_crafted_model_runs_nothing_unless_trusted(workdir, run_cli, tmp_path, monkeypatch):
    from sb3_toss.bdqn import BranchingDQN

    monkeypatch.chdir(tmp_path)
    marker = tmp_path / "pwned"
    _poisoned(workdir / "o2.zip", tmp_path / "evil.zip", marker, "data")
    _poisoned(workdir / "o2.zip", tmp_path / "evil_weights.zip", marker, "policy.pth")

    # The payload in the data file is never unpickled: the model acts on its weights.
    result = run_cli("render", "--model", "evil.zip", "--object", "O2", "--arm", "hand")
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "toss.gif").exists() and not marker.exists()
    # Pickled weights are refused by torch's weights-only reader.
    result = run_cli("pt-table", "--models", "O2=evil_weights.zip", "--object", "O2")
    assert result.returncode == 2 and "evil_weights.zip" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not marker.exists()
    # The payload is live: SB3's full load (BranchingDQN.load, --trust-model) runs it.
    with pytest.raises(Exception):  # noqa: B017 - the payload is not a class; loading fails after it ran
        BranchingDQN.load(tmp_path / "evil.zip", device="cpu")
    assert marker.exists()


def test_resume_unpickles_nothing_from_the_checkpoint(tmp_path, run_cli):
    from dataclasses import replace

    from sb3_toss.training import train

    config = replace(
        TrainConfig(),
        episodes=2,
        prior_episodes=0,
        episode_length=10,
        learning_starts=5,
        checkpoint_every=10,
    )

    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == 15:
                raise KeyboardInterrupt
            return True

    run = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        train(config, run, progress_bar=False, callback_factory=lambda s: [Interrupt()])
    state = json.loads((run / "checkpoint" / "state.json").read_text())
    marker = tmp_path / "pwned"
    (run / "checkpoint" / state["replay_buffer"]).write_bytes(pickle.dumps(_Payload(marker)))
    result = run_cli("train", "--resume", str(run), "--no-progress")
    assert result.returncode == 2 and state["replay_buffer"] in result.stderr, result.stderr
    assert not marker.exists()


def test_the_safe_load_acts_like_sb3s_load(workdir):
    import numpy as np

    from sb3_toss.bdqn import BranchingDQN
    from sb3_toss.models import load_toss_model

    safe = load_toss_model(workdir / "o2.zip")
    full = BranchingDQN.load(workdir / "o2.zip", device="cpu")
    obs = np.random.default_rng(0).uniform(-1, 1, (64, 6)).astype(np.float32)
    assert np.array_equal(safe.predict(obs, deterministic=True)[0], full.predict(obs)[0])
    assert safe.toss_object == {"name": "O2", "size_mm": [65.0, 30.0, 93.0]}
    assert os.path.getsize(workdir / "o2.zip") > 0


def test_a_model_records_its_action_grid_and_is_refused_on_another(workdir, tmp_path):
    from sb3_toss.envs.toss_env import ACTION_RANGES_DEG, TossEnv
    from sb3_toss.errors import UsageError
    from sb3_toss.models import load_toss_model, toss_grid
    from sb3_toss.training import TrainConfig, build_model

    assert toss_grid()["ranges_deg"][0] == list(ACTION_RANGES_DEG[0]) == [-190.0, -90.0]
    env = TossEnv(observe_neighbours=True)  # the default run's crowd ranker reads them
    model = build_model(TrainConfig(), env)
    env.close()
    model.save(tmp_path / "m.zip")
    for trusted in (False, True):
        assert load_toss_model(tmp_path / "m.zip", trusted=trusted).toss_grid == toss_grid()
        # A model made on Toss-v0 through SB3 alone records the env's grid too.
        assert load_toss_model(workdir / "o2.zip", trusted=trusted).toss_grid == toss_grid()
        # One from before grids were recorded was made on the first, narrower grid.
        with pytest.raises(UsageError, match=r"old.zip records no action grid"):
            load_toss_model(workdir / "old.zip", trusted=trusted)
        with pytest.raises(UsageError, match=r"wide.zip was trained on the action grid"):
            load_toss_model(workdir / "wide.zip", trusted=trusted)
