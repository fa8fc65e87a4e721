"""The ballistic action features against an independent computation, and the critic that
takes them."""

import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th

import sb3_toss  # noqa: F401
from sb3_toss import BranchingDQN
from sb3_toss.bdqn.policies import register_action_features
from sb3_toss.envs import toss_env
from sb3_toss.envs.ballistic import (
    FEATURES,
    GRAVITY,
    LANDING_HEIGHT,
    TossFeatures,
    steep_lobs,
    toss_features,
)
from sb3_toss.envs.kinematics import GRASP_DEPTH, forward_kinematics
from sb3_toss.envs.robot import Robot, swing
from sb3_toss.envs.scene import PEDESTAL_HEIGHT
from sb3_toss.envs.toss_env import ACTION_NVEC, action_to_angles
from sb3_toss.models import load_toss_model


def grasp_point(q: np.ndarray) -> np.ndarray:
    """World grasp point at joint angles ``q``: the flange frame (standard DH), the base on
    the pedestal turned by pi, the grasp GRASP_DEPTH along the tool axis."""
    flange = forward_kinematics(q, tool_offset=GRASP_DEPTH)[:3, 3]
    # Base yaw pi: (x, y) -> (-x, -y).
    return np.array([-flange[0], -flange[1], flange[2] + PEDESTAL_HEIGHT])


def by_hand(action: np.ndarray) -> dict[str, float]:
    """The features from the time law sampled around the release and finite differences."""
    start, release = action_to_angles(action)
    robot = Robot(None, (0.0, 0.0, PEDESTAL_HEIGHT), math.pi)
    q1 = 0.3  # any aim: the features live in the swing plane
    profile = swing(robot.configuration(q1, start), robot.configuration(q1, release))
    t, h = profile.release_time, 1e-6
    q_rel, _ = profile.sample(t)
    before, after = grasp_point(profile.sample(t - h)[0]), grasp_point(profile.sample(t)[0])
    velocity = (after - before) / h
    direction = robot.toss_direction(q1)
    p = grasp_point(q_rel)
    s, z = float(p[:2] @ direction), float(p[2] - LANDING_HEIGHT)
    vs, vz = float(velocity[:2] @ direction), float(velocity[2])
    flight = (vz + math.sqrt(vz * vz + 2 * GRAVITY * z)) / GRAVITY
    return {"land_s": s + vs * flight, "flight_time": flight, "release_s": s, "release_z": z}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_features_match_forward_kinematics_and_the_time_law(seed):
    rng = np.random.default_rng(seed)
    actions = np.stack([rng.integers(n, size=20) for n in ACTION_NVEC], axis=1)
    features = toss_features(actions)
    for action, row in zip(actions, features, strict=True):
        expected = by_hand(action)
        for name, value in expected.items():
            assert row[FEATURES.index(name)] == pytest.approx(value, abs=2e-4), name


def test_flight_time_solves_the_ballistic_equation():
    rng = np.random.default_rng(3)
    actions = np.stack([rng.integers(n, size=200) for n in ACTION_NVEC], axis=1)
    f = {name: col for name, col in zip(FEATURES, toss_features(actions).T, strict=True)}
    t, z, vz = f["flight_time"], f["release_z"], f["speed_z"]
    np.testing.assert_allclose(z + vz * t - 0.5 * GRAVITY * t * t, 0.0, atol=1e-4)
    np.testing.assert_allclose(f["land_s"], f["release_s"] + f["speed_s"] * t, atol=1e-5)
    # Every release is above the landing height (the action ranges keep the tool high).
    assert (z > 0).all() and (t > 0).all()


def test_features_module_is_batched_and_scaled():
    module = TossFeatures()
    bins = th.as_tensor(np.stack([np.arange(6) % np.array(ACTION_NVEC)] * 6).reshape(2, 3, 6))
    out = module(bins)
    assert out.shape == (2, 3, len(FEATURES))
    raw = TossFeatures(scaled=False)(bins)
    np.testing.assert_allclose(
        out.numpy(), ((raw - module.centre) / module.scale).numpy(), rtol=1e-6
    )
    # The scale is the container's: over the tosses whose flight ends above it most
    # features lie within 1; over the whole grid (tosses backwards, lobs) within a few units.
    rng = np.random.default_rng(0)
    many = th.as_tensor(np.stack([rng.integers(n, size=5000) for n in ACTION_NVEC], axis=1))
    scaled = module(many)
    land = TossFeatures(scaled=False)(many)[:, FEATURES.index("land_s")]
    towards = (land > 0.25) & (land < 0.85)
    assert scaled.abs().max() < 7.0
    assert (scaled[towards].abs() < 1.0).float().mean() > 0.8


def physics_model(**kwargs):
    env = gym.make("sb3_toss/Toss-v0", cpattern="C1F1M0")
    policy_kwargs = {"head": "critic", "action_features": "toss-ballistic", "candidates": 256}
    return BranchingDQN(
        "MlpPolicy", env, gamma=0.0, seed=0, device="cpu", policy_kwargs=policy_kwargs, **kwargs
    )


def test_physics_critic_saves_and_loads_with_the_safe_loader(tmp_path):
    model = physics_model(learning_starts=10)
    model.learn(40)
    obs = np.random.default_rng(0).uniform(-1, 1, (7, 6)).astype(np.float32)
    model.save(tmp_path / "m.zip")
    loaded = load_toss_model(tmp_path / "m.zip")
    assert loaded.q_net.action_features == "toss-ballistic"
    np.testing.assert_array_equal(
        loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0]
    )


def test_action_features_are_checked():
    env = gym.make("sb3_toss/Toss-v0")
    with pytest.raises(ValueError, match="action_features='nope'"):
        BranchingDQN("MlpPolicy", env, policy_kwargs={"head": "critic", "action_features": "nope"})
    with pytest.raises(ValueError, match="needs head='critic'"):
        BranchingDQN("MlpPolicy", env, policy_kwargs={"action_features": "toss-ballistic"})


def test_registered_features_reach_the_critic():
    register_action_features("test-ballistic", "sb3_toss.envs.ballistic:TossFeatures")
    env = gym.make("sb3_toss/Toss-v0")
    policy_kwargs = {"head": "critic", "action_features": "test-ballistic", "candidates": 8}
    net = BranchingDQN("MlpPolicy", env, policy_kwargs=policy_kwargs, device="cpu").q_net
    assert isinstance(net.features_module, TossFeatures)
    # The observation (6), the bins (6) and the eight features.
    assert net.torso[0].in_features == 6 + 6 + len(FEATURES)


def test_a_wider_search_when_acting_leaves_training_unchanged(tmp_path):
    """act_candidates / act_sweeps widen only the deterministic search: the training search
    (exploration, its starts) is the narrow one's exactly, and the deterministic action is
    the wide search's, also after the safe load."""
    narrow = physics_model()
    wide = BranchingDQN(
        "MlpPolicy",
        gym.make("sb3_toss/Toss-v0", cpattern="C1F1M0"),
        gamma=0.0,
        seed=0,
        device="cpu",
        policy_kwargs={
            "head": "critic",
            "action_features": "toss-ballistic",
            "candidates": 256,
            "act_candidates": 4096,
            "act_sweeps": 3,
        },
    )
    wide.q_net.load_state_dict(narrow.q_net.state_dict())
    net = wide.q_net
    np.testing.assert_array_equal(net.start_actions[:256], narrow.q_net.start_actions)
    obs = th.as_tensor(np.random.default_rng(1).uniform(-1, 1, (64, 6)).astype(np.float32))
    with th.no_grad():
        np.testing.assert_array_equal(
            net._predict(obs, deterministic=False), narrow.q_net._predict(obs, deterministic=False)
        )
        acted = net._predict(obs, deterministic=True)
        features = net.extract_features(obs, net.features_extractor)
        np.testing.assert_array_equal(acted, net._search(features, 4096, 3) + net.action_start)
        # Its starts hold the narrow ones: the best start is at least as good.
        best_wide = net.critic_values(obs, net._search(features, 4096, 0))
        best_narrow = net.critic_values(obs, net._search(features, 256, 0))
        assert (best_wide >= best_narrow).all() and (best_wide > best_narrow).any()
    wide.save(tmp_path / "w.zip")
    loaded = load_toss_model(tmp_path / "w.zip")
    np.testing.assert_array_equal(loaded.predict(obs.numpy(), deterministic=True)[0], acted.numpy())


def test_set_act_search_on_a_loaded_critic_matches_building_it_wide(tmp_path):
    narrow = physics_model()
    narrow.save(tmp_path / "n.zip")
    loaded = load_toss_model(tmp_path / "n.zip")
    loaded.q_net.set_act_search(1024, 3)
    built = BranchingDQN(
        "MlpPolicy",
        gym.make("sb3_toss/Toss-v0"),
        device="cpu",
        policy_kwargs={
            "head": "critic",
            "action_features": "toss-ballistic",
            "candidates": 256,
            "act_candidates": 1024,
            "act_sweeps": 3,
        },
    ).q_net
    np.testing.assert_array_equal(loaded.q_net.start_actions, built.start_actions)
    assert loaded.q_net.act_search == (1024, 3)
    with pytest.raises(ValueError, match="act_candidates=0"):
        loaded.q_net.set_act_search(0, 1)


def test_aimed_starts_read_the_target_and_pick_aimed_upright_actions():
    from sb3_toss.envs.ballistic import AimedStarts, aimed_starts_spec
    from sb3_toss.envs.relabel import TossRelabeller
    from sb3_toss.objects import get_object
    from sb3_toss.reward import RewardConfig

    obj = get_object("O1")
    spec = aimed_starts_spec(obj)
    assert spec.pop("name") == "toss-aimed"
    starts = AimedStarts(**spec, pool=20000)
    relabeller = TossRelabeller(obj, RewardConfig())
    obs = th.zeros(relabeller.n_slots, 6)
    obs[:, -2:] = th.as_tensor(relabeller.codes)
    # The target distance decoded from the observation is the relabeller's.
    np.testing.assert_allclose(starts.target_distance(obs).numpy(), relabeller.plane, atol=1e-6)
    chosen = starts(obs, 64)
    assert chosen.shape == (relabeller.n_slots, 64, 6)
    columns = np.moveaxis(toss_features(chosen.numpy()), -1, 0)
    f = dict(zip(FEATURES, columns, strict=True))
    miss = np.abs(f["land_s"] - relabeller.plane[:, None])
    assert (miss < 0.10).all() and (np.abs(f["land_tilt"]) < 0.8).all()
    # The paper state's fixed target.
    paper = aimed_starts_spec(obj, paper_state=True)
    assert paper["target"] == pytest.approx(relabeller.plane[relabeller.index((1, 2))])
    with pytest.raises(ValueError, match="grid"):
        AimedStarts()
    with pytest.raises(ValueError, match="pool=0"):
        AimedStarts(**spec, pool=0)
    with pytest.raises(ValueError, match="window=-1"):
        AimedStarts(**spec, window=-1.0)


def test_critic_with_aimed_starts_acts_from_them_and_loads_safely(tmp_path):
    from sb3_toss.envs.ballistic import aimed_starts_spec

    env = gym.make("sb3_toss/Toss-v0")
    spec = aimed_starts_spec(env.unwrapped.obj, pool=4096)
    policy_kwargs = {
        "head": "critic",
        "action_features": "toss-ballistic",
        "candidates": 128,
        "sweeps": 0,
        "search_starts": spec,
    }
    model = BranchingDQN("MlpPolicy", env, device="cpu", seed=0, policy_kwargs=policy_kwargs)
    obs = np.random.default_rng(0).uniform(-1, 1, (9, 6)).astype(np.float32)
    acted, _ = model.predict(obs, deterministic=True)
    starts = model.q_net.starts_module(th.as_tensor(obs), 128).numpy()
    # Without sweeps the greedy action is one of the observation's own aimed starts.
    assert all((starts[i] == acted[i]).all(axis=1).any() for i in range(len(obs)))
    model.save(tmp_path / "a.zip")
    loaded = load_toss_model(tmp_path / "a.zip")
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], acted)
    with pytest.raises(ValueError, match="search_starts="):
        BranchingDQN(
            "MlpPolicy",
            env,
            device="cpu",
            policy_kwargs={"head": "critic", "search_starts": {"name": "toss-aimed"}},
        )
    with pytest.raises(ValueError, match="needs head='critic'"):
        BranchingDQN("MlpPolicy", env, device="cpu", policy_kwargs={"search_starts": spec})


def test_steep_lobs_are_aimed_upright_and_steepest_first():
    distance = 0.72  # the far row
    lobs = steep_lobs(distance, 16, seed=5)
    assert lobs.shape == (16, 6)
    np.testing.assert_array_equal(lobs, steep_lobs(distance, 16, seed=5))
    f = {name: col for name, col in zip(FEATURES, toss_features(lobs).T, strict=True)}
    assert (np.abs(f["land_s"] - distance) < 0.02).all()
    assert (np.abs(f["land_tilt"]) < math.radians(30.0)).all()
    assert (f["release_z"] > 0).all() and (f["speed_s"] > 0).all()
    descent = np.degrees(np.arctan2(-f["impact_speed_z"], f["speed_s"]))
    assert (np.diff(descent) <= 1e-9).all()
    # Fewer are the first of the same.
    np.testing.assert_array_equal(steep_lobs(distance, 4, seed=5), lobs[:4])
    # The env's grid holds lobs steeper than 80 degrees there; the grid 30 degrees narrower
    # at each end, the one before it, none above 80.
    assert descent[-1] > 80.0
    narrow = tuple((lo + 30.0, hi - 30.0) for lo, hi in toss_env.ACTION_RANGES_DEG)
    steepest = steep_lobs(distance, 1, seed=5, ranges_deg=narrow)
    old = dict(zip(FEATURES, toss_features(steepest, narrow)[0], strict=True))
    assert np.degrees(np.arctan2(-old["impact_speed_z"], old["speed_s"])) < 80.0
