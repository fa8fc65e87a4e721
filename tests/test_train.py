"""Training protocol, run folder, checkpoint/resume and the ``sb3-toss train`` command."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch as th

from sb3_toss import BranchingDQN
from sb3_toss.reward import RewardConfig
from sb3_toss.training import TrainConfig, train

# No crowd playbook: even scaled down to this budget it adds seconds to every run here;
# tests/test_playbook.py trains with one.
TINY = TrainConfig(
    episodes=2,
    prior_episodes=1,
    episode_length=10,
    learning_starts=5,
    checkpoint_every=0,
    crowd_playbook=False,
)


def test_config_round_trip(tmp_path):
    config = replace(TINY, reward=RewardConfig(alpha=2.0), size_mm=(100.0, 50.0, 120.0))
    config.save(tmp_path / "c.json")
    assert TrainConfig.load(tmp_path / "c.json") == config


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"episodes": 0}, "episodes=0"),
        ({"object_name": "O7"}, "O7"),
        ({"gamma": 1.5}, "gamma=1.5"),
        ({"size_mm": (100.0, -5.0, 20.0)}, "-5"),
        ({"arm": "half"}, "arm='half'"),
        ({"head": "deep"}, "head='deep'"),
        ({"head": "sequential", "dueling": True}, "dueling=True needs head='branching'"),
        ({"head": "critic", "dueling": True}, "dueling=True needs head='branching'"),
        ({"relabel_ratio": 1.5}, "relabel_ratio=1.5"),
        ({"action_features": "gravity"}, "action_features='gravity'"),
        ({"action_features": 3}, "action_features=3 must be a name"),
        ({"local_noise": -1.0}, "local_noise=-1.0 must be at least 0"),
        ({"aimed_search": "yes"}, "aimed_search='yes' must be true or false"),
        ({"aimed_training": 1}, "aimed_training=1 must be true or false"),
        (
            {"head": "critic", "aimed_search": False, "aimed_training": True},
            "aimed_training=True needs aimed",
        ),
        ({"search_candidates": 0}, "search_candidates=0 must be a positive integer"),
        ({"head": "landing", "aimed_search": False}, "head='landing' needs aimed_search=True"),
        ({"head": "landing", "relabel_ratio": 0.5}, "does not apply to head='landing'"),
        ({"search_candidates": 2.5}, "search_candidates=2.5 must be an integer"),
        ({"training_candidates": 0}, "training_candidates=0 must be a positive integer"),
        ({"training_candidates": "all"}, "training_candidates='all' must be an integer or null"),
        ({"relabel_ratio": "most"}, "relabel_ratio='most'"),
        ({"cpattern": 3}, "cpattern=3 must be a C-pattern label"),
        ({"learning_rate": "fast"}, "learning_rate='fast' must be a finite number"),
        ({"gamma": None}, "gamma=None must be a finite number"),
        ({"gamma": float("nan")}, "gamma=nan"),
        ({"net_arch": 5}, "net_arch=5 must be a list"),
        ({"net_arch": [64, 0]}, "net_arch=\\[64, 0\\]"),
        ({"reward": 5}, "reward=5 must be an object"),
        ({"size_mm": [100, 50]}, "size_mm=\\[100, 50\\] must be null or"),
        ({"paper_state": "no"}, "paper_state='no' must be true or false"),
        ({"dueling": 1}, "dueling=1 must be true or false"),
        ({"batch_size": 1e9}, "batch_size=1000000000.0 must be an integer"),
        ({"batch_size": 10**9, "buffer_size": 10**6}, "batch_size=1000000000 must be at most"),
        ({"buffer_size": 10**13}, "buffer_size=10000000000000 needs about"),
        ({"episodes": True}, "episodes=True must be an integer"),
        ({"seed": "0"}, "seed='0' must be an integer"),
        ({"prior_episodes": 1.5}, "prior_episodes=1.5 must be an integer or null"),
        ({"head": 3}, "head=3 must be a string"),
        ({"relabel_ratio": 0.5, "paper_state": True}, "paper_state=False"),
        ({"cpattern": "C9F9M9"}, "unknown C-pattern 'C9F9M9'"),
        ({"cpattern": "C2F2M0", "paper_state": True}, "has walls"),
        ({"fill": 1.5}, "fill=1.5 must be a probability"),
        ({"n_critics": 0}, "n_critics=0 must be a positive integer"),
        ({"n_critics": 2.5}, "n_critics=2.5 must be an integer or null"),
        ({"paper_state": True, "observe_neighbours": True}, "observe_neighbours=True needs"),
        (
            {"head": "critic", "relabel_ratio": 0.5, "observe_neighbours": True},
            "relabel_ratio=0.5 cannot aim tosses at other slots",
        ),
        ({"fill": "half"}, "fill='half' must be a finite number"),
        ({"neighbours": "no"}, "neighbours='no' must be true or false"),
        ({"crowd_episodes": -1}, "crowd_episodes=-1 must be 0 or more"),
        ({"crowd_episodes": 0.5}, "crowd_episodes=0.5 must be an integer or null"),
        ({"crowd_k": 0}, "crowd_k=0 must be a positive integer"),
        ({"crowd_k": "all"}, "crowd_k='all' must be an integer"),
        ({"crowd_value": "yes"}, "crowd_value='yes' must be true or false"),
        ({"crowd_touch": 1}, "crowd_touch=1 must be true or false"),
        ({"seed": -1}, "seed=-1 must be 0 to 2\\*\\*32 - 1"),
        ({"crowd_pick": "best"}, "crowd_pick='best': expected one of"),
        ({"crowd_pick": "touch"}, "crowd_pick='touch' needs the touch head"),
        ({"crowd_playbook": "yes"}, "crowd_playbook='yes' must be true, false or null"),
        ({"train_while_stepping": 1}, "train_while_stepping=1 must be true or false"),
        ({"head": "critic", "crowd_episodes": 5}, "crowd_episodes=5 needs head='landing'"),
        ({"paper_state": True, "crowd_episodes": 5}, "crowd_episodes=5 needs paper_state=False"),
        (
            {"observe_neighbours": True, "crowd_episodes": 5},
            "crowd_episodes=5 needs observe_neighbours=False",
        ),
    ],
)
def test_config_rejects_bad_values(changes, message):
    with pytest.raises(ValueError, match=message):
        replace(TINY, **changes)


def test_crowd_stage_default_follows_the_learner():
    """The landing critic on the target-conditioned state gets a crowd stage of 0.2 of the
    main stage's episodes; the paper state, the other heads and a seeing critic none."""
    assert TrainConfig().n_crowd_episodes == 200
    assert replace(TINY, episodes=1).n_crowd_episodes == 1  # at least one
    assert TrainConfig(paper_state=True).n_crowd_episodes == 0
    assert TrainConfig(head="critic").n_crowd_episodes == 0
    assert TrainConfig(observe_neighbours=True).n_crowd_episodes == 0
    assert TrainConfig(crowd_episodes=7).stage_timesteps("crowd") == 210


def test_config_file_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        TrainConfig.load(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ValueError, match="not readable JSON"):
        TrainConfig.load(tmp_path / "bad.json")
    (tmp_path / "unknown.json").write_text(json.dumps({"episodez": 3}))
    with pytest.raises(ValueError, match="episodez"):
        TrainConfig.load(tmp_path / "unknown.json")


def test_train_writes_run_folder_and_main_starts_from_prior(tmp_path):
    model = train(TINY, tmp_path, progress_bar=False)
    for name in ("prior.zip", "model.zip", "rewards.csv", "reward_curve.png", "config.json"):
        assert (tmp_path / name).exists(), name
    assert any((tmp_path / "tb").iterdir())
    log = pd.read_csv(tmp_path / "rewards.csv")
    assert (log["stage"] == "prior").sum() == 10
    assert (log["stage"] == "main").sum() == 20
    assert (log["stage"] == "crowd").sum() == 10  # 0.2 of the main stage's 2 episodes, >= 1
    assert np.isfinite(log["reward"]).all()
    assert {f"a{k}" for k in range(6)} <= set(log.columns)
    assert TrainConfig.load(tmp_path / "config.json") == TINY
    loaded = BranchingDQN.load(tmp_path / "model.zip")
    # The default learner: the critic with the swing's ballistic landing as an input.
    assert loaded.q_net.head == "critic"
    assert loaded.q_net.action_features == "toss-ballistic"
    # The crowd ranker, trained: the observation codes the eight cells around the target.
    assert loaded.q_net.crowd["k"] == 32 and bool(loaded.q_net.crowd_ready)
    assert loaded.q_net.crowd["value"]  # the ranker reads the critic's value too
    assert not loaded.crowd_training
    obs = np.zeros((3, 14), dtype=np.float32)
    obs[1, 4:12] = 1.0  # boxes all around: the ranker chooses
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )


def test_crowd_stage_trains_the_ranker_and_leaves_the_critic_as_the_main_stage_made_it(
    tmp_path,
):
    """The critic does not read the cells the crowd stage adds to the observation: its
    weights after a run with the crowd stage are those of the same run without it, and of a
    run whose ranker does not read the critic's value. The touch head learned during the main
    stage, beside the critic and without moving it."""
    config = replace(TINY, prior_episodes=0)
    with_crowd = train(config, tmp_path / "crowd", progress_bar=False)
    without = train(replace(config, crowd_episodes=0), tmp_path / "plain", progress_bar=False)
    no_value = train(replace(config, crowd_value=False), tmp_path / "novalue", progress_bar=False)
    touching = train(replace(config, crowd_touch=True), tmp_path / "touch", progress_bar=False)
    assert with_crowd.q_net.crowd["value"] and not no_value.q_net.crowd["value"]
    assert not with_crowd.q_net.crowd["touch"] and with_crowd.touch_optimizer is None
    assert touching.q_net.crowd["touch"] and touching.touch_optimizer.state_dict()["state"]
    touch_state = touching.q_net.state_dict()
    no_value_state = no_value.q_net.state_dict()
    assert with_crowd.observation_space.shape == (14,)
    assert without.observation_space.shape == (6,) and without.q_net.crowd is None
    crowd_state = with_crowd.q_net.state_dict()
    plain_state = without.q_net.state_dict()
    assert {k for k in crowd_state if not k.startswith("crowd")} == set(plain_state)
    assert {k for k in touch_state if not k.startswith(("crowd", "touch"))} == set(plain_state)
    for name, value in plain_state.items():
        assert th.equal(crowd_state[name], value), name
        assert th.equal(no_value_state[name], value), name
        assert th.equal(touch_state[name], value), name
    log = pd.read_csv(tmp_path / "crowd" / "rewards.csv")
    plain_log = pd.read_csv(tmp_path / "plain" / "rewards.csv")
    pd.testing.assert_frame_equal(log[log["stage"] == "main"], plain_log)
    for other in ("novalue", "touch"):
        other_log = pd.read_csv(tmp_path / other / "rewards.csv")
        pd.testing.assert_frame_equal(other_log[other_log["stage"] == "main"], plain_log)
    # The crowd stage's tosses were among boxes: C-patterns with movable neighbours.
    assert log.loc[log["stage"] == "crowd", "cpattern"].str.contains("M[1-4]").any()


def test_crowd_picks_are_the_networks():
    from sb3_toss.bdqn.policies import CROWD_PICKS as network_picks
    from sb3_toss.training import CROWD_PICKS

    assert CROWD_PICKS == network_picks


def test_touch_pick_skips_the_crowd_stage_and_chooses_by_the_touch_head(tmp_path):
    """``crowd_pick="touch"``: no crowd stage, a model that observes the cells and, where a
    box stands beside the slot, tosses the one of the critic's best with the highest touch
    score; the critic is the one a run without it trains."""
    config = replace(TINY, prior_episodes=0, crowd_touch=True, crowd_pick="touch")
    assert config.n_crowd_episodes == 0
    model = train(config, tmp_path / "pick", progress_bar=False)
    plain = train(
        replace(TINY, prior_episodes=0, crowd_episodes=0), tmp_path / "plain", progress_bar=False
    )
    log = pd.read_csv(tmp_path / "pick" / "rewards.csv")
    assert set(log["stage"]) == {"main"}
    q_net = model.q_net
    assert q_net.crowd["pick"] == "touch" and not bool(q_net.crowd_ready)
    state = q_net.state_dict()
    for name, value in plain.q_net.state_dict().items():
        assert th.equal(state[name], value), name
    obs = np.random.default_rng(0).uniform(-1, 1, (4, 14)).astype(np.float32)
    obs[:, 4:12] = 0.0
    obs[:2, 5] = 1.0  # a box in the cell nearer the arm in the first two
    acted, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        proposals = q_net.crowd_proposals(th.as_tensor(obs))
        scores = q_net.touch_scores(th.as_tensor(obs), proposals)
    start = np.asarray(q_net.action_start)
    for i in range(2):
        np.testing.assert_array_equal(acted[i] - start, proposals[i, scores[i].argmax()].numpy())
    np.testing.assert_array_equal(
        acted[2:], plain.predict(obs[2:][:, [0, 1, 2, 3, 12, 13]], deterministic=True)[0]
    )


def test_aimed_search_when_acting_leaves_training_bit_identical(tmp_path):
    """The default aims the search when acting only: the trained weights, the reward log and
    the training search's actions are those of a run without it."""
    config = replace(TINY, prior_episodes=0, head="critic")
    train(config, tmp_path / "aimed", progress_bar=False)
    train(replace(config, aimed_search=False), tmp_path / "plain", progress_bar=False)
    aimed = BranchingDQN.load(tmp_path / "aimed" / "model.zip")
    plain = BranchingDQN.load(tmp_path / "plain" / "model.zip")
    assert aimed.q_net.search_starts["name"] == "toss-aimed"
    assert len(aimed.q_net.search_starts["grid"]) == 4
    assert plain.q_net.search_starts is None
    for a, b in zip(
        aimed.policy.state_dict().values(), plain.policy.state_dict().values(), strict=True
    ):
        assert th.equal(a, b)
    log_a = pd.read_csv(tmp_path / "aimed" / "rewards.csv")
    log_b = pd.read_csv(tmp_path / "plain" / "rewards.csv")
    pd.testing.assert_frame_equal(log_a, log_b)


def test_train_the_landing_head(tmp_path):
    """head='landing' trains the landing critic in both stages, from its landing buffer,
    aimed in training, without relabelling, and saves a model the safe loader reads."""
    from sb3_toss.envs.landing import LandingReplayBuffer
    from sb3_toss.models import load_toss_model

    config = replace(TINY, head="landing")
    assert config.relabel == 0.0
    train(config, tmp_path, progress_bar=False)
    model = load_toss_model(tmp_path / "model.zip")
    assert model.q_net.landing == {} and model.q_net.sweeps == 0
    assert model.q_net.starts_in_training and model.q_net.search_starts["name"] == "toss-aimed"
    assert model.replay_buffer_class is LandingReplayBuffer
    log = pd.read_csv(tmp_path / "rewards.csv")
    assert len(log) == 40 and log.landing_s.notna().all()  # prior 10, main 20, crowd 10


def test_train_sequential_heads_on_the_full_arm(tmp_path):
    config = replace(TINY, head="sequential", arm="full")
    train(config, tmp_path, progress_bar=False)
    loaded = BranchingDQN.load(tmp_path / "model.zip")
    assert loaded.q_net.head == "sequential"
    assert loaded.q_net.action_features is None  # the critic's alone
    assert TrainConfig.load(tmp_path / "config.json").arm == "full"


def test_train_critic_relabels_the_main_stage_only(tmp_path):
    from stable_baselines3.common.buffers import ReplayBuffer

    from sb3_toss.envs.relabel import RelabelReplayBuffer

    config = replace(TINY, head="critic", relabel_ratio=0.5, checkpoint_every=15)
    model = train(config, tmp_path, progress_bar=False)
    assert isinstance(model.replay_buffer, RelabelReplayBuffer)
    assert model.replay_buffer.relabeller.reward_config.mode == "main"
    assert model.q_net.head == "critic"
    prior = BranchingDQN.load(tmp_path / "prior.zip")
    assert prior.replay_buffer_class is ReplayBuffer  # the prior reward is not eq. 2
    assert TrainConfig.load(tmp_path / "config.json").relabel_ratio == 0.5


def test_relabelling_is_on_by_default_where_a_reward_critic_has_a_target():
    assert TrainConfig(head="critic").relabel == 0.8
    assert TrainConfig(head="critic", paper_state=True).relabel == 0.0
    assert TrainConfig(head="critic", relabel_ratio=0.0).relabel == 0.0
    assert TrainConfig().relabel == 0.0  # the landing critic needs none


def interrupt_at(toss: int):
    """An SB3 callback that presses Ctrl-C at the stage's ``toss``-th toss."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Interrupt(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == toss:
                raise KeyboardInterrupt
            return True

    return Interrupt()


def test_interrupted_run_keeps_checkpoint_and_resumes(tmp_path):
    config = replace(TINY, prior_episodes=0, crowd_episodes=0)
    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path, progress_bar=False, callback_factory=lambda s: [interrupt_at(7)])
    ckpt = tmp_path / "checkpoint"
    state = json.loads((ckpt / "state.json").read_text())
    assert state["stage"] == "main" and state["timesteps"] == 7
    assert state["replay_buffer"] == "replay_buffer_main_7_steps.npz"
    assert sorted(p.name for p in ckpt.iterdir()) == [
        "model_main_7_steps.zip",
        "replay_buffer_main_7_steps.npz",
        "state.json",
    ]
    assert len(pd.read_csv(tmp_path / "rewards.csv")) == 7
    model = train(config, tmp_path, resume=True, progress_bar=False)
    assert model.num_timesteps == 20
    # The buffer came back with the checkpoint: only the toss whose callback was
    # interrupted, before SB3 stored it, is missing.
    assert model.replay_buffer.size() == 19
    assert len(pd.read_csv(tmp_path / "rewards.csv")) == 20
    with pytest.raises(ValueError, match="finished"):
        train(config, tmp_path, resume=True, progress_bar=False)


def test_interrupted_crowd_stage_resumes_from_its_checkpoint(tmp_path):
    config = replace(TINY, prior_episodes=0)

    def interrupt_crowd(stage: str) -> list:
        return [interrupt_at(4)] if stage == "crowd" else []

    with pytest.raises(KeyboardInterrupt):
        train(config, tmp_path, progress_bar=False, callback_factory=interrupt_crowd)
    state = json.loads((tmp_path / "checkpoint" / "state.json").read_text())
    assert state["stage"] == "crowd" and state["timesteps"] == 4
    # The main stage's model stays usable meanwhile: its ranker is not trained, so the
    # critic acts alone.
    main = BranchingDQN.load(tmp_path / "model.zip")
    assert not bool(main.q_net.crowd_ready)
    model = train(config, tmp_path, resume=True, progress_bar=False)
    assert model.num_timesteps == 10 and bool(model.q_net.crowd_ready)
    log = pd.read_csv(tmp_path / "rewards.csv")
    assert (log["stage"] == "main").sum() == 20 and (log["stage"] == "crowd").sum() == 10
    assert not log.duplicated(["stage", "env", "timestep"]).any()


def test_the_time_budget_rule_at_its_breakpoints():
    from sb3_toss.training import (
        END_RESERVE,
        PLAYBOOK_TOSS_SHARE,
        crowd_must_stop,
        playbook_seconds,
    )

    assert (PLAYBOOK_TOSS_SHARE, END_RESERVE) == (0.65, 15.0)
    # 600 s in, 0.06 s a step, a 140 s playbook: 600.06 + 140 + 15 = 755.06 s.
    assert not crowd_must_stop(600.0, 0.06, 140.0, 900.0)
    assert not crowd_must_stop(600.0, 0.06, 140.0, 755.06 + 1e-9)
    assert crowd_must_stop(600.0, 0.06, 140.0, 755.06 - 1e-9)
    # No reserve: 800.06 + 80 = 880.06 s.
    assert not crowd_must_stop(800.0, 0.06, 80.0, 900.0, reserve=0.0)
    assert crowd_must_stop(800.0, 0.06, 80.0, 880.0, reserve=0.0)
    # The whole playbook's at most 19,844 tosses at 0.65 of a 25 ms crowd toss each.
    assert playbook_seconds(TrainConfig(), 6000, 0.025) == pytest.approx(0.65 * 19844 * 0.025)
    # After 3,490 crowd tosses at most 8,692, at 40 ms a crowd toss.
    assert playbook_seconds(TrainConfig(), 3490, 0.04) == pytest.approx(0.65 * 8692 * 0.04)
    assert playbook_seconds(TrainConfig(), 3490, 0.04, share=1.0) == pytest.approx(347.68)


def test_a_time_budget_ends_the_crowd_stage_early_and_the_run_finishes(tmp_path, capsys):
    config = replace(TINY, prior_episodes=0)
    assert TrainConfig().time_budget == 900.0 and config.stage_timesteps("crowd") == 10
    # Gone before the crowd stage starts: it stops after its first step, the main stage whole.
    short = replace(config, time_budget=1e-3)
    model = train(short, tmp_path / "short", progress_bar=False)
    log = pd.read_csv(tmp_path / "short" / "rewards.csv")
    assert (log["stage"] == "main").sum() == 20 and (log["stage"] == "crowd").sum() == 1
    assert model.num_timesteps == 1
    timings = pd.read_csv(tmp_path / "short" / "timings.csv")
    assert timings["part"].tolist() == ["main", "crowd"] and timings["tosses"].tolist() == [20, 1]
    assert (timings["seconds"] > 0).all()
    assert "time budget 0.001 s: the crowd stage stopped after 1 of its 10 tosses" in (
        capsys.readouterr().err
    )
    loaded = BranchingDQN.load(tmp_path / "short" / "model.zip")
    assert loaded.observation_space.shape == (14,)
    with pytest.raises(ValueError, match="finished"):
        train(short, tmp_path / "short", resume=True, progress_bar=False)
    # No budget, or one it fits: the whole stage, and the same main stage.
    for budget in (None, 900.0):
        train(replace(config, time_budget=budget), tmp_path / str(budget), progress_bar=False)
        full = pd.read_csv(tmp_path / str(budget) / "rewards.csv")
        assert (full["stage"] == "crowd").sum() == 10
        pd.testing.assert_frame_equal(full[full["stage"] == "main"], log[log["stage"] == "main"])
    assert "time budget" not in capsys.readouterr().err


@pytest.mark.parametrize("budget", [0, -5.0, "15min", True, float("inf")])
def test_bad_time_budgets_are_refused(budget):
    with pytest.raises(ValueError, match="time_budget=.* must be a positive number of seconds"):
        TrainConfig(time_budget=budget)


def test_train_two_envs(tmp_path):
    config = replace(TINY, n_envs=2, prior_episodes=0)
    model = train(config, tmp_path / "run", progress_bar=False)
    log = pd.read_csv(tmp_path / "run" / "rewards.csv")
    assert (log["stage"] == "main").sum() == 20 and (log["stage"] == "crowd").sum() == 10
    assert set(log["env"]) == {0, 1}
    # Its gradient steps ran while the simulators tossed: as many as in SB3's order.
    assert model.train_while_stepping
    plain = replace(config, train_while_stepping=False)
    in_turn = train(plain, tmp_path / "in-turn", progress_bar=False)
    assert not in_turn.train_while_stepping
    assert model._n_updates == in_turn._n_updates > 0


def test_cli_train_short_run(tmp_path, run_cli):
    out = run_cli(
        "train",
        "--object",
        "O2",
        "--episodes",
        "1",
        "--prior-episodes",
        "0",
        "--run-dir",
        str(tmp_path / "run"),
        "--no-progress",
    )
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "run" / "model.zip").exists()
    assert (tmp_path / "run" / "reward_curve.png").exists()


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--object", "O9"], "O9"),
        (["--episodes", "-3"], "-3"),
        (["--resume", "/nonexistent/run"], "/nonexistent/run"),
        (["--config", "/nonexistent/config.json"], "/nonexistent/config.json"),
        (["--size", "100", "0", "50"], "--size 0"),
    ],
)
def test_cli_train_bad_arguments(args, needle, run_cli):
    out = run_cli("train", *args)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], out.stderr


@pytest.mark.slow
def test_short_training_beats_random(tmp_path):
    """A short run's greedy tosses beat random actions on the same scenes and grasps."""
    from sb3_toss.envs.toss_env import TossEnv, observes_neighbours

    config = replace(TrainConfig(), episodes=150, prior_episodes=15, seed=3)
    model = train(config, tmp_path, progress_bar=False)
    # The scene and grasp draws do not depend on the actions, so the same seed gives both
    # envs the same sequence and the comparison is paired.
    seen = observes_neighbours(model)  # the crowd ranker's observation
    env = TossEnv(object_name="O1", observe_neighbours=seen)
    rng_env = TossEnv(object_name="O1", observe_neighbours=seen)
    obs, _ = env.reset(seed=123)
    rng_env.reset(seed=123)
    rng_env.action_space.seed(123)
    diff = []
    for _ in range(300):
        action, _ = model.predict(obs, deterministic=True)
        obs, r, _, trunc, _ = env.step(action)
        diff.append(r - rng_env.step(rng_env.action_space.sample())[1])
        if trunc:
            obs, _ = env.reset()
            rng_env.reset()
    diff = np.asarray(diff)
    standard_error = diff.std(ddof=1) / np.sqrt(len(diff))
    assert diff.mean() > max(0.3, 2.0 * standard_error), (diff.mean(), standard_error)


@pytest.mark.parametrize(
    "argv, expected",
    [
        ([], {"head": "landing", "gamma": 0.0, "relabel": 0.0}),
        (["--head", "critic"], {"head": "critic", "gamma": 0.0, "relabel": 0.8}),
        (["--paper-learner"], {"head": "branching", "gamma": 0.8, "relabel": 0.0}),
        (["--paper-learner", "--head", "critic"], {"head": "critic", "gamma": 0.8}),
        (["--paper-state", "--cpattern", "C1F1M0"], {"relabel": 0.0, "cpattern": "C1F1M0"}),
        ([], {"neighbours": False}),
        (["--neighbours"], {"neighbours": True}),
        ([], {"time_budget": 900.0}),
        (["--time-budget", "20"], {"time_budget": 1200.0}),
        (["--time-budget", "0"], {"time_budget": None}),
        (["--time-budget", "20", "--set", "time_budget=30"], {"time_budget": 30.0}),
    ],
)
def test_train_flags_set_the_learner(argv, expected, tmp_path):
    from sb3_toss.cli import build_parser
    from sb3_toss.commands.train import _config

    argv = ["train", *argv, "--run-dir", str(tmp_path / "run")]
    config, _ = _config(build_parser().parse_args(argv))
    for name, value in expected.items():
        assert getattr(config, name) == value, name
    if "--paper-learner" in argv and "--head" not in argv:
        assert config.branch_exploration == "joint" and config.exploration_fraction == 1.0


def test_a_run_from_before_the_playbook_resumes_without_one(tmp_path):
    import json

    from sb3_toss.cli import build_parser
    from sb3_toss.commands.train import _config

    def resumed(data):
        (tmp_path / "config.json").write_text(json.dumps(data))
        return _config(build_parser().parse_args(["train", "--resume", str(tmp_path)]))[0]

    data = TrainConfig().to_dict()
    assert resumed(data).playbook  # saved today: null, so built by the crowd stage
    assert resumed(data).playbook_diagonal and resumed(data).playbook_model
    assert resumed(data).playbook_open
    del data["playbook_open"]  # saved before the open container's entries
    assert not resumed(data).playbook_open and resumed(data).playbook_model
    del data["playbook_diagonal"], data["playbook_model"]  # saved before the corner entries
    assert not resumed(data).playbook_diagonal and not resumed(data).playbook_model
    assert resumed(data).playbook
    del data["crowd_playbook"]  # saved before the field: trained, and resumed, without one
    assert resumed(data).crowd_playbook is False and not resumed(data).playbook
    # A config file for a new run takes today's default whatever it omits.
    (tmp_path / "new.json").write_text(json.dumps(data))
    argv = ["train", "--config", str(tmp_path / "new.json"), "--run-dir", str(tmp_path / "r")]
    assert _config(build_parser().parse_args(argv))[0].playbook


@pytest.mark.slow
def test_sigkilled_run_resumes_with_every_toss_logged_once(tmp_path, run_cli):
    """SIGKILL four times, --resume each time: the log holds every toss of the three stages
    exactly once, in order, and matches the model's toss count. Two kills come at random
    moments, two just after the log was written past the last checkpoint (every 400
    tosses; the log is written every 300), where only cutting it back keeps it right."""
    import signal
    import time

    config = replace(TINY, episodes=150, prior_episodes=10, checkpoint_every=400)
    config.save(tmp_path / "config.json")
    run = tmp_path / "run"
    argv = ["train", "--config", str(tmp_path / "config.json"), "--run-dir", str(run)]
    rng = np.random.default_rng(0)

    def log_ahead_of_checkpoint() -> bool:
        try:
            state = json.loads((run / "checkpoint" / "state.json").read_text())
            return (run / "rewards.csv").stat().st_size > state["log_bytes"]
        except (OSError, ValueError, KeyError):
            return False

    for kill in range(4):
        proc = subprocess.Popen(
            [sys.executable, "-m", "sb3_toss.cli", *argv, "--no-progress"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        if kill % 2 == 0:
            while not (run / "rewards.csv").exists() and proc.poll() is None:
                time.sleep(0.05)  # wait out the imports: kill while it tosses
            time.sleep(rng.uniform(0.5, 3.0))
        else:
            while not log_ahead_of_checkpoint() and proc.poll() is None:
                time.sleep(0.01)
        assert proc.poll() is None, "the run ended before it was killed"
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        argv = ["train", "--resume", str(run)]
    out = run_cli(*argv, "--no-progress")
    assert out.returncode == 0, out.stderr
    log = pd.read_csv(run / "rewards.csv")
    for stage, total in (("prior", 100), ("main", 1500), ("crowd", 300)):
        assert log.loc[log["stage"] == stage, "timestep"].tolist() == list(range(1, total + 1))
    assert BranchingDQN.load(run / "model.zip").num_timesteps == 300  # the crowd stage's


@pytest.mark.slow
def test_ctrl_c_with_two_envs_exits_130_with_the_resume_hint(tmp_path):
    """Ctrl-C reaches the whole process group, simulators included: the main process
    saves the checkpoint and exits 130 with two lines, no traceback from the workers."""
    import os
    import signal
    import time

    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "sb3_toss.cli", "train", "--n-envs", "2", "--episodes", "300"]
        + ["--run-dir", str(run), "--no-progress"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's foreground job
        # A foreground job's Ctrl-C is never ignored, even where this suite runs as a
        # background job (which a shell starts with SIGINT ignored, inherited by children).
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    while not (run / "rewards.csv").exists() and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(1.0)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    lines = err.strip().splitlines()
    assert len(lines) == 2 and "--resume" in lines[0] and "Traceback" not in err, err
    state = json.loads((run / "checkpoint" / "state.json").read_text())
    assert state["timesteps"] > 0 and (run / "checkpoint" / state["model"]).exists()


def test_train_flags_an_sb3_user_looks_for(tmp_path, run_cli):
    import numpy as np

    result = run_cli(
        "train", "--episodes", "2", "--prior-episodes", "0", "--run-dir", tmp_path / "run",
        "--set", "episode_length=15", "--set", "reward.beta=3", "--set", "net_arch=[32, 32]",
        "--set", "learning_starts=5", "--save-freq", "0", "--eval-freq", "15",
        "--eval-episodes", "1", "--tensorboard-log", tmp_path / "tb2", "--no-progress",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    config = TrainConfig.load(tmp_path / "run" / "config.json")
    assert (config.episode_length, config.reward.beta, config.net_arch) == (15, 3.0, (32, 32))
    assert config.checkpoint_every == 0
    evaluations = np.load(tmp_path / "run" / "eval" / "evaluations.npz")
    assert evaluations["timesteps"].tolist() == [15, 30]
    assert evaluations["successes"].shape == (2, 1)  # from info["is_success"]
    assert (tmp_path / "run" / "eval" / "best_model.zip").exists()
    assert list((tmp_path / "tb2").iterdir()) and not (tmp_path / "run" / "tb").exists()


def test_the_paper_learner_config_passes_branching_dqns_own_defaults():
    """One source of the paper's settings: TrainConfig with PAPER_LEARNER hands
    BranchingDQN exactly the defaults BranchingDQN itself has."""
    import inspect

    from sb3_toss.training import ALGO_FIELDS, PAPER_LEARNER

    defaults = inspect.signature(BranchingDQN.__init__).parameters
    kwargs = replace(TrainConfig(), **PAPER_LEARNER).algo_kwargs()
    assert set(kwargs) == set(ALGO_FIELDS)
    assert kwargs == {name: defaults[name].default for name in ALGO_FIELDS}
    # ... and the run defaults differ from them only where the docs say they do.
    changed = {k for k, v in TrainConfig().algo_kwargs().items() if v != defaults[k].default}
    assert changed == {"gamma", "exploration_fraction", "branch_exploration"}


def test_main_stage_without_movable_neighbours_by_default():
    from sb3_toss.training import TrainConfig, env_kwargs

    config = TrainConfig()
    assert env_kwargs(config, "main")["neighbours"] is False
    # The prior stage rewards avoiding the objects around the slot: it keeps them, and so
    # does a run in one C-pattern or with neighbours asked for.
    assert env_kwargs(config, "prior")["neighbours"] is True
    assert env_kwargs(replace(config, cpattern="C3F1M2"), "main")["neighbours"] is True
    assert env_kwargs(replace(config, neighbours=True), "main")["neighbours"] is True
    assert env_kwargs(config, "main")["fill"] == 0.0
    assert env_kwargs(replace(config, fill=0.5), "prior")["fill"] == 0.5
    # The crowd ranker reads the neighbourhood (the critic does not): every stage shows it.
    assert env_kwargs(config, "main")["observe_neighbours"] is True
    plain = replace(config, crowd_episodes=0)
    assert env_kwargs(plain, "main")["observe_neighbours"] is False
    # The crowd stage: the 12 C-patterns among the determinator's half-filled scenes.
    assert env_kwargs(config, "crowd")["neighbours"] is True
    assert env_kwargs(config, "crowd")["fill"] == 0.5
    # A toss seen with its neighbourhood is not relabelled for other slots.
    assert replace(config, head="critic", observe_neighbours=True).relabel == 0.0
    assert replace(config, head="critic").relabel == 0.8
    assert env_kwargs(replace(config, observe_neighbours=True), "prior")["observe_neighbours"]


def test_an_ensemble_of_landing_critics_from_the_config():
    from sb3_toss.objects import get_object
    from sb3_toss.training import TrainConfig, policy_kwargs

    obj = get_object("O1")
    # The landing head's default is an ensemble of three; any other head's, one critic.
    assert policy_kwargs(TrainConfig(), obj)["n_critics"] == 3
    assert "n_critics" not in policy_kwargs(TrainConfig(n_critics=1), obj)
    assert "n_critics" not in policy_kwargs(TrainConfig(head="critic"), obj)
    assert policy_kwargs(TrainConfig(head="critic", n_critics=2), obj)["n_critics"] == 2


def test_the_training_search_has_its_own_number_of_starts():
    import gymnasium as gym

    from sb3_toss.objects import get_object
    from sb3_toss.training import TrainConfig, build_model, policy_kwargs

    obj = get_object("O1")
    # The landing critic trains with 1024 starts and acts with search_candidates...
    kwargs = policy_kwargs(TrainConfig(), obj)
    assert (kwargs["candidates"], kwargs["act_candidates"]) == (1024, 2048)
    kwargs = policy_kwargs(TrainConfig(search_candidates=512), obj)
    assert kwargs["candidates"] == 512 and "act_candidates" not in kwargs
    kwargs = policy_kwargs(TrainConfig(training_candidates=300, search_candidates=4096), obj)
    assert (kwargs["candidates"], kwargs["act_candidates"]) == (300, 4096)
    # ...any other critic with search_candidates throughout, unless told.
    kwargs = policy_kwargs(TrainConfig(head="critic"), obj)
    assert kwargs["candidates"] == 2048 and "act_candidates" not in kwargs
    kwargs = policy_kwargs(TrainConfig(head="critic", training_candidates=256), obj)
    assert (kwargs["candidates"], kwargs["act_candidates"]) == (256, 2048)
    # The built model searches that many: 1024 while training, 2048 when acting.
    env = gym.make("sb3_toss/Toss-v0", observe_neighbours=True)
    q_net = build_model(TrainConfig(n_envs=1), env).q_net
    assert q_net.candidates == 1024 and q_net.act_search[0] == 2048
    env.close()


def test_train_threads_use_the_cores_the_simulators_leave_idle(monkeypatch):
    from sb3_toss.commands import train as train_command

    monkeypatch.setattr(train_command.os, "cpu_count", lambda: 8)
    assert [train_command.train_threads(n) for n in (1, 2, 3, 8)] == [1, 2, 2, 2]
    monkeypatch.setattr(train_command.os, "cpu_count", lambda: 1)
    assert train_command.train_threads(4) == 1
    monkeypatch.setattr(train_command.os, "cpu_count", lambda: None)
    assert train_command.train_threads(2) == 1
