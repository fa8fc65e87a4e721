import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from sb3_toss import BranchingDQN
from sb3_toss.envs.relabel import LANDING_KEYS, Landing, RelabelReplayBuffer, TossRelabeller
from sb3_toss.envs.robot import SWING_PLANE_OFFSET, plane_distance
from sb3_toss.errors import UsageError
from sb3_toss.objects import get_object
from sb3_toss.reward import RewardConfig

O1 = get_object("O1")


def test_plane_distance_by_hand():
    # Slot (1, 2) of O1 is centred at (0.472, 0): sqrt(0.472^2 - 0.1333^2).
    assert SWING_PLANE_OFFSET == 0.1333
    assert plane_distance((0.472, 0.0), (0.0, 0.0)) == pytest.approx(0.4527859, abs=1e-6)
    assert plane_distance((0.6, 0.0), (0.0, 0.0)) == pytest.approx(0.5850052, abs=1e-6)
    assert plane_distance((0.05, 0.0), (0.0, 0.0)) == 0.0  # inside the offset


def test_relabelled_landing_and_reward_by_hand():
    relabeller = TossRelabeller(O1, RewardConfig())
    # Aimed at (1, 2), landed 14 cm too far and 2 cm aside, rolled 90 deg, turned 45 deg.
    landing = Landing(True, 0.14, 0.02, 0.30, 90.0, 45.0)
    # Eq. 2 at (1, 2): 1 + [(270/360)^2 + (135/180)^2] + [(0.15 - 0.14)/0.12 + 1 + 0].
    assert relabeller.reward(landing) == pytest.approx(1 + 1.125 + 0.01 / 0.12 + 1)
    # Aimed at (2, 2), 0.585005 - 0.452786 m further along its plane: 0.78 cm too far.
    moved = relabeller.moved(landing, (1, 2), (2, 2))
    assert moved.dx_signed == pytest.approx(0.14 - 0.1322193, abs=1e-6)
    assert moved[2:] == landing[2:]
    assert relabeller.reward(moved) == pytest.approx(1 + 1.125 + 1 + 1)
    # Aimed at (0, 2), 12.8 cm nearer: 26.8 cm too far, no position reward along X.
    assert relabeller.reward(relabeller.moved(landing, (1, 2), (0, 2))) == pytest.approx(
        1 + 1.125 + 0 + 1
    )
    # A release failure that fell off the shelf: R_tr = -10, r_z = -1.
    dropped = Landing(False, -0.5, 0.3, 0.0, 400.0, 200.0)
    assert relabeller.reward(relabeller.moved(dropped, (1, 2), (3, 4))) == -11.0


def test_target_codes_round_trip():
    relabeller = TossRelabeller(O1, RewardConfig())
    for index in range(relabeller.n_slots):
        code = relabeller.target_code(relabeller.slot(index))
        assert relabeller.slot_index(code) == index
    assert relabeller.slot(7) == (1, 2)


def test_env_relabels_its_own_toss_exactly():
    env = gym.make("sb3_toss/Toss-v0").unwrapped
    try:
        relabeller = env.relabeller()
        obs, _ = env.reset(seed=3, options={"slot": (2, 1)})
        assert relabeller.slot_index(obs[-2:]) == 2 * 5 + 1
        _, reward, _, _, info = env.step(np.array([14, 11, 8, 10, 7, 9]))
        landing = Landing(*(info[k] for k in LANDING_KEYS))
        same = relabeller.moved(landing, (2, 1), (2, 1))
        assert relabeller.reward(same) == pytest.approx(reward)
    finally:
        env.close()
    with pytest.raises(ValueError, match="paper_state=False"):
        gym.make("sb3_toss/Toss-v0", paper_state=True).unwrapped.relabeller()
    prior = RewardConfig(mode="prior")
    with pytest.raises(ValueError, match="'prior' reward"):
        gym.make("sb3_toss/Toss-v0", reward_config=prior).unwrapped.relabeller()


def _buffer(ratio: float, free_only: bool = False, achieved: float = 0.0) -> RelabelReplayBuffer:
    obs_space = spaces.Box(-1.0, 1.0, (6,), np.float32)
    return RelabelReplayBuffer(
        50,
        obs_space,
        spaces.MultiDiscrete([28, 22, 16, 21, 15, 18]),
        device="cpu",
        n_envs=2,
        relabeller=TossRelabeller(O1, RewardConfig()),
        relabel_ratio=ratio,
        free_only=free_only,
        achieved_ratio=achieved,
    )


def _fill(buffer: RelabelReplayBuffer, touched: bool = False) -> list[Landing]:
    relabeller = buffer.relabeller
    rng = np.random.default_rng(0)
    landings = []
    for _ in range(10):
        obs, infos, rewards = [], [], []
        for _ in range(2):
            slot = relabeller.slot(int(rng.integers(20)))
            landing = Landing(True, *rng.uniform(-0.1, 0.1, 2), 0.3, *rng.uniform(0, 200, 2))
            landings.append(landing)
            obs.append(np.r_[rng.uniform(-1, 1, 4), relabeller.target_code(slot)])
            infos.append({**landing._asdict(), "wall_contacts": int(touched)})
            rewards.append(relabeller.reward(landing))
        obs = np.asarray(obs, np.float32)
        buffer.add(obs, obs, np.zeros((2, 6)), np.asarray(rewards), np.zeros(2), infos)
    return landings


def test_buffer_relabels_the_share_asked_for_with_the_rewards_of_the_new_slot():
    np.random.seed(0)  # noqa: NPY002  (the buffer samples with NumPy's global generator)
    buffer = _buffer(1.0)
    _fill(buffer)
    relabeller = buffer.relabeller
    batch = buffer.sample(256)
    obs, next_obs = batch.observations.numpy(), batch.next_observations.numpy()
    np.testing.assert_array_equal(obs[:, -2:], next_obs[:, -2:])
    stored = {tuple(o[:4].round(6)): i for i, o in enumerate(buffer.observations.reshape(-1, 6))}
    moved_any = False
    for o, reward in zip(obs, batch.rewards.numpy()[:, 0], strict=True):
        i = stored[tuple(o[:4].round(6))]
        pos, env = divmod(i, 2)
        landing = Landing(*buffer.landings[pos, env].astype(float))
        old = relabeller.slot(buffer.slots[pos, env])
        new = relabeller.slot(relabeller.slot_index(o[-2:]))
        moved_any |= new != old
        expected = relabeller.reward(relabeller.moved(landing, old, new))
        assert reward == pytest.approx(expected, abs=1e-5)
    assert moved_any
    # Nothing stored is changed by sampling.
    unchanged = _buffer(0.0)
    _fill(unchanged)
    np.testing.assert_array_equal(buffer.rewards, unchanged.rewards)
    np.testing.assert_array_equal(buffer.observations, unchanged.observations)


def test_buffer_without_relabelling_is_sb3s():
    np.random.seed(1)  # noqa: NPY002
    buffer = _buffer(0.0)
    _fill(buffer)
    batch = buffer.sample(64)
    stored = {
        tuple(o.round(6)): r
        for o, r in zip(buffer.observations.reshape(-1, 6), buffer.rewards.reshape(-1), strict=True)
    }
    for o, r in zip(batch.observations.numpy(), batch.rewards.numpy()[:, 0], strict=True):
        assert stored[tuple(o.round(6))] == pytest.approx(r)


def test_free_only_keeps_the_slot_of_tosses_that_touched_something():
    np.random.seed(2)  # noqa: NPY002
    buffer = _buffer(1.0, free_only=True)
    _fill(buffer, touched=True)
    batch = buffer.sample(128)
    stored = {tuple(o.round(6)) for o in buffer.observations.reshape(-1, 6)}
    assert all(tuple(o.round(6)) in stored for o in batch.observations.numpy())
    free = _buffer(1.0, free_only=True)
    _fill(free)
    assert free.free.sum() == 20
    moved = [tuple(o.round(6)) not in stored for o in free.sample(128).observations.numpy()]
    assert any(moved)


def test_buffer_checks_its_input():
    with pytest.raises(ValueError, match="relabel_ratio=1.5"):
        _buffer(1.5)
    with pytest.raises(ValueError, match=r"6 values\), got shape \(4,\)"):
        RelabelReplayBuffer(
            10,
            spaces.Box(-1.0, 1.0, (4,), np.float32),
            spaces.MultiDiscrete([2, 2]),
            relabeller=TossRelabeller(O1, RewardConfig()),
        )


@pytest.mark.slow
def test_bdqn_learns_with_the_relabelling_buffer(tmp_path):
    env = gym.make("sb3_toss/Toss-v0", cpattern="C1F1M0")
    model = BranchingDQN(
        "MlpPolicy",
        env,
        seed=0,
        device="cpu",
        learning_starts=32,
        replay_buffer_class=RelabelReplayBuffer,
        replay_buffer_kwargs={"relabeller": env.unwrapped.relabeller()},
        policy_kwargs={"head": "critic", "candidates": 64},
    )
    model.learn(120)
    assert model._n_updates > 0
    assert math.isfinite(model.replay_buffer.landings.sum())
    model.save(tmp_path / "m.zip")
    model.save_replay_buffer(tmp_path / "buffer.pkl")
    loaded = BranchingDQN.load(tmp_path / "m.zip", env=env, device="cpu")
    loaded.load_replay_buffer(tmp_path / "buffer.pkl")
    np.testing.assert_array_equal(loaded.replay_buffer.landings, model.replay_buffer.landings)
    loaded.learn(40, reset_num_timesteps=False)
    env.close()


def test_batch_rewards_equal_the_scalar_reward_at_every_breakpoint():
    relabeller = TossRelabeller(O1, RewardConfig(alpha=0.5, beta=2.0))
    # Each measurement at, just inside and just beyond its thresholds (and far away).
    xs = [0.0, 0.03, 0.0300001, 0.09, 0.15, 0.1500001, -0.04, 1.0, math.inf]
    ys = [0.0, 0.03, -0.045, 0.06, 0.0600001]
    zs = [0.2999999, 0.30, 0.5]
    angles = [0.0, 90.0, -90.0, 180.0, 180.0001, 360.0, 360.0001, math.inf]
    rows = [
        (released, x, y, z, a, b)
        for released in (0.0, 1.0)
        for x in xs
        for y in ys
        for z in zs
        for a, b in zip(angles, reversed(angles), strict=True)
    ]
    scalar = [relabeller.reward(Landing(bool(r[0]), *r[1:])) for r in rows]
    np.testing.assert_array_equal(relabeller.rewards(np.array(rows)), scalar)
    # One by hand: released, 9 cm too far (r_x = 0.5), 4.5 cm aside (r_y = 0.5), on the
    # shelf, rolled 180 and turned 90 deg: 1 + 0.5 * (0.25 + 0.25) + 2 * (0.5 + 0.5 + 0).
    hand = relabeller.rewards(np.array([[1.0, 0.09, 0.045, 0.3, 180.0, 90.0]]))
    assert hand[0] == pytest.approx(1 + 0.25 + 2.0)


def test_achieved_relabelling_aims_at_the_row_where_the_box_landed():
    np.random.seed(2)  # noqa: NPY002
    buffer = _buffer(1.0, achieved=1.0)
    landings = _fill(buffer)
    relabeller = buffer.relabeller
    batch = buffer.sample(256)
    stored = {tuple(o[:4].round(6)): i for i, o in enumerate(buffer.observations.reshape(-1, 6))}
    cols = set()
    for o, reward in zip(batch.observations.numpy(), batch.rewards.numpy()[:, 0], strict=True):
        pos, env = divmod(stored[tuple(o[:4].round(6))], 2)
        landing = Landing(*buffer.landings[pos, env].astype(float))
        old = relabeller.slot(buffer.slots[pos, env])
        new = relabeller.slot(relabeller.slot_index(o[-2:]))
        cols.add(new[1])
        landed = relabeller.plane[relabeller.index(old)] + landing.dx_signed
        # No row of the new slot's column is nearer the landing than the new slot's row.
        column = [relabeller.plane[relabeller.index((r, new[1]))] for r in range(4)]
        assert abs(column[new[0]] - landed) == pytest.approx(min(abs(c - landed) for c in column))
        moved = relabeller.moved(landing, old, new)
        if min(column) <= landed <= max(column):
            assert abs(moved.dx_signed) < 0.07  # rows are about 0.13 m apart
        assert reward == pytest.approx(relabeller.reward(moved), abs=1e-5)
    assert len(cols) == 5 and len(landings) == 20


def test_achieved_ratio_is_checked():
    with pytest.raises(UsageError, match="achieved_ratio=1.5"):
        _buffer(0.5, achieved=1.5)
