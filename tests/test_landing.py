"""The landing critic: its success probability by hand, the landing buffer, the env's
landing distance, training, save/load in a fresh process, and its errors."""

from __future__ import annotations

import math
import textwrap

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss import BranchingDQN
from sb3_toss.bdqn import LANDING_FIELDS
from sb3_toss.envs import landing as landing_module
from sb3_toss.envs.ballistic import aimed_starts_spec
from sb3_toss.envs.landing import LandingReplayBuffer, landing_row
from sb3_toss.envs.robot import plane_distance
from sb3_toss.envs.scene import ARM_BASE_XY, SHELF_HEIGHT, World
from sb3_toss.envs.toss import measure_landing
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object

NVEC = [28, 22, 16, 21, 15, 18]


def landing_kwargs(pool: int = 4096, **more) -> dict:
    return {
        "head": "critic",
        "action_features": "toss-ballistic",
        "search_starts": aimed_starts_spec(get_object("O1"), pool=pool),
        "starts_in_training": True,
        "candidates": 64,
        "sweeps": 0,
        "landing": {},
        **more,
    }


def phi(x: float) -> float:
    return 0.5 * (1.0 + math.erf(x / math.sqrt(2.0)))


def test_success_probability_by_hand():
    env = gym.make("sb3_toss/Toss-v0")
    model = BranchingDQN(
        "MlpPolicy",
        env,
        device="cpu",
        replay_buffer_class=LandingReplayBuffer,
        policy_kwargs=landing_kwargs(),
    )
    q_net = model.q_net
    assert q_net.landing_window == (0.04, 0.03)
    sure = 30.0  # sigmoid(30) = 1 - 9e-14
    # Rest position predicted at the target (prior 0.40 + residual 0.05) with the window as
    # its standard deviation, across the plane centred with the window as deviation too.
    out = th.tensor([sure, sure, 0.05, 2 * math.log(0.04), 0.0, 2 * math.log(0.03), sure])
    p = q_net.success(out, th.tensor(0.45), th.tensor(0.40))
    assert float(p) == pytest.approx((phi(1) - phi(-1)) ** 2, abs=1e-6)  # 0.6827^2 = 0.4661
    # One window too far along the plane: Phi(0) - Phi(-2) along it.
    p = q_net.success(out, th.tensor(0.41), th.tensor(0.40))
    assert float(p) == pytest.approx((phi(0) - phi(-2)) * (phi(1) - phi(-1)), abs=1e-6)
    # Each logit multiplies in its probability: even odds of release halve the value.
    half = out.clone()
    half[0] = 0.0
    assert float(q_net.success(half, th.tensor(0.45), th.tensor(0.40))) == pytest.approx(
        0.5 * (phi(1) - phi(-1)) ** 2, abs=1e-6
    )
    env.close()


def test_env_reports_where_the_box_came_to_rest_along_the_plane():
    env = gym.make("sb3_toss/Toss-v0", cpattern="C1F1M0")
    env.reset(seed=3)
    slot = env.unwrapped._slot
    info = env.step(env.action_space.sample())[4]
    centre = env.unwrapped.world.grid.slot_center(*slot)
    assert info["landing_s"] == pytest.approx(
        plane_distance(centre, ARM_BASE_XY) + info["dx_signed"], abs=1e-12
    )
    row = landing_row(info)
    assert len(row) == len(LANDING_FIELDS)
    assert row[0] == float(info["released"]) and row[5] == float(info["in_slot"])
    env.close()


def test_the_buffer_and_the_critic_agree_on_the_columns():
    assert landing_module.LANDING_FIELDS == LANDING_FIELDS


#: One toss's info as Toss-v0 gives it, the fields landing_row reads
TOSS_INFO = {
    "released": True,
    "d_z": 0.30,
    "landing_s": 0.5,
    "dx_signed": 0.02,
    "dy_signed": -0.01,
    "in_slot": True,
    "fits": False,
}


def test_landing_row_by_hand():
    info = TOSS_INFO
    assert landing_row(info) == [1.0, 1.0, 0.5, 0.02, -0.01, 1.0]
    # Ended 2 cm below the shelf's top: fell off. Not released: neither.
    assert landing_row({**info, "d_z": 0.28})[:2] == [1.0, 0.0]
    assert landing_row({**info, "released": False})[:2] == [0.0, 0.0]


def test_landing_row_label_fits():
    assert landing_row(TOSS_INFO)[5] == 1.0
    assert landing_row(TOSS_INFO, "fits")[5] == 0.0
    with pytest.raises(UsageError, match="label='tilt'"):
        LandingReplayBuffer(
            8, spaces.Box(-1.0, 1.0, (4,)), spaces.MultiDiscrete(NVEC), label="tilt"
        )


@pytest.fixture(scope="module")
def hand_world():
    world = World(get_object("O1"), arm="hand")
    yield world
    world.close()


@pytest.mark.parametrize(
    ("dxy", "yaw_deg", "fits"),
    [
        # O1 is 116 x 49 mm in a 128 x 61 mm cell: a box at a neighbour's centre stands
        # 64 + 6 - 58 = 12 mm away along x and 30.5 + 6 - 24.5 = 12 mm across.
        ((0.0, 0.0), 0.0, True),
        ((0.0, 0.0115), 0.0, True),
        ((0.0, 0.0125), 0.0, False),
        ((0.0115, 0.0), 0.0, True),
        ((0.0125, 0.0), 0.0, False),
        # Turned: 58 sin(a) + 24.5 cos(a) across is 34.2 mm at 10 deg, 38.7 at 15 (36.5 fit).
        ((0.0, 0.0), 10.0, True),
        ((0.0, 0.0), 15.0, False),
    ],
)
def test_fits_is_clear_of_a_box_at_every_neighbours_centre(hand_world, dxy, yaw_deg, fits):
    world, slot = hand_world, (1, 2)
    world.reset()
    obj, centre = world.obj, world.grid.slot_center(*slot)
    box = world.flyer
    position = (centre[0] + dxy[0], centre[1] + dxy[1], SHELF_HEIGHT + obj.height / 2)
    world.sim.set_pose(box, position, world.sim.quaternion((0.0, 0.0, math.radians(yaw_deg))))
    landing = measure_landing(world, box, slot, np.array([1.0, 0.0]), {})
    assert landing.in_slot
    assert landing.fits is fits


def test_buffer_samples_each_toss_with_its_own_landing():
    np.random.seed(0)  # noqa: NPY002  (the buffer samples with NumPy's global generator)
    buffer = LandingReplayBuffer(
        40, spaces.Box(-1.0, 1.0, (4,), np.float32), spaces.MultiDiscrete(NVEC), "cpu", n_envs=2
    )
    for i in range(30):
        obs = np.full((2, 4), i, np.float32) + np.array([[0.0], [0.5]], np.float32)
        infos = [
            {
                "released": True,
                "d_z": 0.3,
                "landing_s": float(o[0]),
                "dx_signed": 0.0,
                "dy_signed": 0.0,
                "in_slot": bool(i % 2),
            }
            for o in obs
        ]
        buffer.add(obs, obs, np.zeros((2, 6)), np.zeros(2), np.zeros(2), infos)
    batch = buffer.sample(64)
    # Every sampled landing is the one stored with the sampled observation.
    np.testing.assert_array_equal(batch.landings[:, 2].numpy(), batch.observations[:, 0].numpy())
    np.testing.assert_array_equal(
        batch.landings[:, 5].numpy(), np.floor(batch.observations[:, 0].numpy()) % 2
    )
    with pytest.raises(UsageError, match="missing"):
        buffer.add(obs, obs, np.zeros((2, 6)), np.zeros(2), np.zeros(2), [{}, {}])


def small_landing_model(env, **more) -> BranchingDQN:
    """A landing critic that starts learning after 32 tosses."""
    return BranchingDQN(
        "MlpPolicy",
        env,
        seed=0,
        device="cpu",
        learning_starts=32,
        gamma=0.0,
        replay_buffer_class=LandingReplayBuffer,
        policy_kwargs=landing_kwargs(**more),
    )


def test_landing_critic_learns_saves_and_acts_the_same_in_a_fresh_process(tmp_path, fresh_process):
    env = gym.make("sb3_toss/Toss-v0")
    model = small_landing_model(env)
    before = [p.detach().clone() for p in model.policy.q_net.parameters()]
    model.learn(80)
    assert model._n_updates > 0
    assert any(
        not th.equal(a, b) for a, b in zip(before, model.policy.q_net.parameters(), strict=True)
    )
    obs = np.random.default_rng(0).uniform(-1, 1, (7, 6)).astype(np.float32)
    acted, _ = model.predict(obs, deterministic=True)
    # Without sweeps the greedy action is one of the observation's aimed starts.
    starts = model.q_net.starts_module(th.as_tensor(obs), 64).numpy()
    assert all((starts[i] == acted[i]).all(axis=1).any() for i in range(len(obs)))
    model.save(tmp_path / "landing.zip")
    np.save(tmp_path / "obs.npy", obs)
    assert load_toss_model(tmp_path / "landing.zip").q_net.landing == {}
    code = textwrap.dedent(
        f"""
        import json, numpy as np
        from sb3_toss.models import load_toss_model
        model = load_toss_model({str(tmp_path / "landing.zip")!r})
        actions, _ = model.predict(np.load({str(tmp_path / "obs.npy")!r}), deterministic=True)
        print(json.dumps(actions.tolist()))
        """
    )
    np.testing.assert_array_equal(fresh_process(code), acted)
    env.close()


def test_a_critic_that_sees_the_neighbours_reads_them_and_loads_safely(tmp_path):
    env = gym.make("sb3_toss/Toss-v0", neighbours=True, fill=0.5, observe_neighbours=True)
    model = small_landing_model(env, n_critics=2)
    model.learn(64)
    obs = np.random.default_rng(1).uniform(-1, 1, (16, 14)).astype(np.float32)
    acted, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "seen.zip")
    loaded = load_toss_model(tmp_path / "seen.zip")
    assert loaded.observation_space.shape == (14,)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], acted)
    # The target is still read from the last two values: the aimed starts ignore the cells.
    other = obs.copy()
    other[:, 4:12] = -other[:, 4:12]
    starts = model.q_net.starts_module
    assert th.equal(starts(th.as_tensor(obs), 64), starts(th.as_tensor(other), 64))
    # The critic's values do read them.
    q_net, idx = model.q_net, th.as_tensor(acted - np.asarray(model.q_net.action_start))
    with th.no_grad():
        values = q_net.critic_values(th.as_tensor(obs), idx)
        changed = q_net.critic_values(th.as_tensor(other), idx)
    assert not th.allclose(values, changed)
    env.close()


def test_landing_critic_refuses_what_it_cannot_use():
    env = gym.make("sb3_toss/Toss-v0")
    with pytest.raises(UsageError, match="LandingReplayBuffer"):
        BranchingDQN("MlpPolicy", env, device="cpu", policy_kwargs=landing_kwargs())
    for bad, message in [
        ({"search_starts": None}, "needs head='critic' with search_starts"),
        ({"anchors": 16}, "and no anchors"),
        ({"landing": {"window": [0.04]}}, "window=\\[0.04\\]"),
        ({"landing": {"width": 1}}, "expected {'window'"),
        ({"landing": {"window": [0.04, -0.1]}}, "two positive distances"),
    ]:
        with pytest.raises(UsageError, match=message):
            BranchingDQN(
                "MlpPolicy",
                env,
                device="cpu",
                replay_buffer_class=LandingReplayBuffer,
                policy_kwargs=landing_kwargs(**bad),
            )
    env.close()


def test_landing_loss_is_the_likelihood_written_out():
    """The loss against the same likelihood computed by hand in NumPy on one minibatch:
    release and shelf by cross-entropy, the rest position and the lateral error by Gaussian
    NLL over the boxes on the shelf, upright in the slot over the boxes near its centre."""
    env = gym.make("sb3_toss/Toss-v0")
    model = BranchingDQN(
        "MlpPolicy",
        env,
        device="cpu",
        seed=1,
        replay_buffer_class=LandingReplayBuffer,
        policy_kwargs=landing_kwargs(),
    )
    rng = np.random.default_rng(0)
    n = 12
    obs = th.as_tensor(rng.uniform(-1, 1, (n, 6)), dtype=th.float32)
    actions = th.as_tensor(np.stack([rng.integers(k, size=n) for k in NVEC], 1))
    released = np.array([1, 1, 1, 1, 1, 1, 1, 1, 0, 0, 1, 1], float)
    on_shelf = np.array([1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 1, 1], float)
    dx = np.array([0.01, -0.03, 0.05, 0.0, 0.2, -0.039, 0.0, 0.1, 0.0, 0.3, 0.02, 0.0])
    dy = np.array([0.0, 0.02, 0.0, 0.031, 0.0, -0.01, 0.0, 0.0, 0.0, 0.0, 0.029, 0.01])
    in_slot = np.array([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 1], float)
    landing_s = 0.45 + dx
    landings = np.column_stack([released, on_shelf, landing_s, dx, dy, in_slot])
    data = type("Samples", (), {})()
    data.observations, data.actions = obs, actions
    data.landings = th.as_tensor(landings, dtype=th.float32)
    with th.no_grad():
        loss = float(model._landing_loss(data, 0.0))
        out, prior = model.q_net.landing_outputs(obs, actions)
    out, prior = out.double().numpy(), prior.double().numpy()

    def bce(logit, label, weight=1.0):
        p = 1.0 / (1.0 + np.exp(-logit))
        return np.mean(-weight * (label * np.log(p) + (1 - label) * np.log(1 - p)))

    def nll(error, mean, log_var):
        log_var = np.clip(log_var, -12.0, 4.0)
        terms = 0.5 * (log_var + (error - mean) ** 2 / np.exp(log_var))
        return (terms * on_shelf).sum() / on_shelf.sum()

    near = on_shelf * (np.abs(dx) < 0.04) * (np.abs(dy) < 0.03)
    assert near.tolist() == [1, 1, 0, 0, 0, 1, 0, 0, 0, 0, 1, 1]  # 0.031 across is out
    expected = (
        bce(out[:, 0], released)
        + bce(out[:, 1], on_shelf, released)
        + nll(landing_s - prior, out[:, 2], out[:, 3])
        + nll(dy, out[:, 4], out[:, 5])
        + bce(out[:, 6], in_slot, near) * n / near.sum()
    )
    assert loss == pytest.approx(expected, rel=1e-5)
    env.close()


def histogram_model(**more) -> BranchingDQN:
    return BranchingDQN(
        "MlpPolicy",
        gym.make("sb3_toss/Toss-v0"),
        device="cpu",
        seed=1,
        replay_buffer_class=LandingReplayBuffer,
        policy_kwargs=landing_kwargs(landing={"bin": 0.01, **more}),
    )


def test_histogram_success_probability_by_hand():
    q_net = histogram_model().q_net
    # 80 bins of 1 cm along (+-0.40 m) and 30 across (+-0.15 m), an overflow bin either side.
    assert (q_net.n_along, len(q_net.across_edges) + 1) == (82, 32)
    assert q_net.heads.out_features == 2 + 82 + 32 + 1
    sure, never = 30.0, -30.0

    def outputs(along: th.Tensor, across: th.Tensor) -> th.Tensor:
        return th.cat([th.tensor([sure, sure]), along, across, th.tensor([sure])])

    # Every inner bin equally likely: the window's share of each span, 8/80 along and 6/30
    # across, whether or not the window's ends fall on bin edges.
    flat = outputs(
        th.tensor([never] + [0.0] * 80 + [never]), th.tensor([never] + [0.0] * 30 + [never])
    )
    for target in (0.45, 0.455):
        p = q_net.success(flat, th.tensor(target), th.tensor(0.45))
        assert float(p) == pytest.approx(0.1 * 0.2, rel=1e-6)
    # The window reaching past the histogram's end: 6 of its 8 cm are inside.
    p = q_net.success(flat, th.tensor(0.45 + 0.38), th.tensor(0.45))
    assert float(p) == pytest.approx(0.06 / 0.8 * 0.2, rel=1e-6)
    # All mass in bin [0.05, 0.06) beyond the prior: the window 0.05 beyond it covers the
    # bin whole, the window 0.095 beyond it (0.055 to 0.135) half; overflow counts nothing.
    peak = th.full((82,), never)
    peak[1 + 45] = sure
    centred = th.full((32,), never)
    centred[1 + 15] = sure  # [0, 0.01) across
    out = outputs(peak, centred)
    assert float(q_net.success(out, th.tensor(0.50), th.tensor(0.45))) == pytest.approx(
        1.0, abs=1e-6
    )
    assert float(q_net.success(out, th.tensor(0.545), th.tensor(0.45))) == pytest.approx(
        0.5, abs=1e-5
    )
    overflow = th.full((82,), never)
    overflow[-1] = sure
    assert float(q_net.success(outputs(overflow, centred), th.tensor(0.39), th.tensor(0.0))) < 1e-9


def test_histogram_target_by_hand():
    from sb3_toss.bdqn.policies import histogram_target

    edges = th.linspace(-0.4, 0.4, 81, dtype=th.float64)
    x = th.tensor([0.005, 1.0, -0.4], dtype=th.float64)
    target = histogram_target(x, edges, 0.0075)
    assert target.shape == (3, 82)
    np.testing.assert_allclose(target.sum(dim=1).numpy(), 1.0, atol=1e-12)
    # At the centre of bin [0, 0.01): Phi(2/3) - Phi(-2/3) of it, its neighbours the same
    # either side.
    assert float(target[0, 41]) == pytest.approx(phi(2 / 3) - phi(-2 / 3), abs=1e-9)
    assert float(target[0, 40]) == pytest.approx(float(target[0, 42]), abs=1e-12)
    # Beyond the span: all in the overflow bin. On the edge: half in the overflow bin.
    assert float(target[1, -1]) == pytest.approx(1.0, abs=1e-12)
    assert float(target[2, 0]) == pytest.approx(0.5, abs=1e-12)


def test_histogram_loss_is_the_cross_entropy_written_out():
    """As the Gaussian loss test, with HL-Gauss cross-entropies for the two rest positions."""
    from sb3_toss.bdqn.policies import histogram_target

    model = histogram_model()
    rng = np.random.default_rng(0)
    n = 10
    obs = th.as_tensor(rng.uniform(-1, 1, (n, 6)), dtype=th.float32)
    actions = th.as_tensor(np.stack([rng.integers(k, size=n) for k in NVEC], 1))
    released = np.array([1, 1, 1, 1, 1, 1, 1, 0, 1, 1], float)
    on_shelf = np.array([1, 1, 1, 1, 0, 1, 0, 0, 1, 1], float)
    dx = np.array([0.01, -0.03, 0.5, 0.0, 0.2, -0.039, 0.0, 0.0, 0.02, 0.0])
    dy = np.array([0.0, 0.02, 0.0, 0.2, 0.0, -0.01, 0.0, 0.0, 0.029, 0.01])
    in_slot = np.array([1, 0, 0, 0, 0, 1, 0, 0, 1, 1], float)
    landing_s = 0.45 + dx
    data = type("Samples", (), {})()
    data.observations, data.actions = obs, actions
    landings = np.column_stack([released, on_shelf, landing_s, dx, dy, in_slot])
    data.landings = th.as_tensor(landings, dtype=th.float32)
    q_net = model.q_net
    with th.no_grad():
        loss = float(model._landing_loss(data, 0.0))
        out, prior = q_net.landing_outputs(obs, actions)
    out, prior = out.double().numpy(), prior.double().numpy()

    def bce(logit, label, weight=1.0):
        p = 1.0 / (1.0 + np.exp(-logit))
        return np.mean(-weight * (label * np.log(p) + (1 - label) * np.log(1 - p)))

    def cross_entropy(logits, x, edges):
        target = histogram_target(th.as_tensor(x), edges.double(), 0.0075).numpy()
        log_p = logits - logits.max(1, keepdims=True)
        log_p = log_p - np.log(np.exp(log_p).sum(1, keepdims=True))
        return (-(target * log_p).sum(1) * on_shelf).sum() / on_shelf.sum()

    near = on_shelf * (np.abs(dx) < 0.04) * (np.abs(dy) < 0.03)
    expected = (
        bce(out[:, 0], released)
        + bce(out[:, 1], on_shelf, released)
        + cross_entropy(out[:, 2:84], landing_s - prior, q_net.along_edges)
        + cross_entropy(out[:, 84:116], dy, q_net.across_edges)
        + bce(out[:, 116], in_slot, near) * n / near.sum()
    )
    assert loss == pytest.approx(expected, rel=1e-5)


def test_histogram_bin_errors():
    for bad in (0.0, -0.01, 0.1, True, "1cm"):
        with pytest.raises(UsageError, match="landing bin="):
            histogram_model(bin=bad)


def test_an_ensemble_acts_on_its_members_mean_and_learns_each():
    model = BranchingDQN(
        "MlpPolicy",
        gym.make("sb3_toss/Toss-v0"),
        device="cpu",
        seed=2,
        replay_buffer_class=LandingReplayBuffer,
        policy_kwargs=landing_kwargs(n_critics=3),
    )
    q_net = model.q_net
    rng = np.random.default_rng(1)
    obs = th.as_tensor(rng.uniform(-1, 1, (5, 6)), dtype=th.float32)
    actions = th.as_tensor(np.stack([rng.integers(k, size=5) for k in NVEC], 1))
    with th.no_grad():
        features = q_net.extract_features(obs, q_net.features_extractor)
        target = q_net.starts_module.target_distance(features)
        members = []
        for k in range(3):
            out, prior = q_net.landing_outputs(obs, actions, k)
            members.append(q_net.success(out, target, prior))
        value = q_net.critic_values(obs, actions)
    # Three members with their own weights, and the value is their mean.
    assert not th.allclose(members[0], members[1])
    np.testing.assert_allclose(value.numpy(), th.stack(members).mean(0).numpy(), rtol=1e-5)
    # The loss is the sum of the members' own.
    released = np.ones(5)
    landings = np.column_stack(
        [released, released, 0.45 + 0.01 * np.arange(5), 0.01 * np.arange(5), np.zeros(5), released]
    )
    data = type("Samples", (), {})()
    data.observations, data.actions = obs, actions
    data.landings = th.as_tensor(landings, dtype=th.float32)
    with th.no_grad():
        total = float(model._landing_loss(data, 0.0))
        each = [
            float(
                model._member_landing_loss(*q_net.landing_outputs(obs, actions, k), data.landings)
            )
            for k in range(3)
        ]
    assert total == pytest.approx(sum(each), rel=1e-6)
    assert len(set(each)) == 3


def crowd_model(env, **crowd) -> BranchingDQN:
    """A small landing critic with a crowd ranker, in ``env`` (14-value observation)."""
    return small_landing_model(env, crowd={"k": 8, "net_arch": [32, 32], **crowd})


def test_crowd_ranker_chooses_among_the_critics_best_only_where_a_box_is_around():
    """Hand-set ranker weights: its logit is the first factor's bin (scaled, plus 1), so where
    a box stands next to the target it picks the critic's proposal with the largest first
    bin; with none (or untrained) the critic's own best."""
    env = gym.make("sb3_toss/Toss-v0", observe_neighbours=True)
    model = crowd_model(env)
    q_net = model.q_net
    with th.no_grad():
        for layer in q_net.crowd_net:
            if isinstance(layer, th.nn.Linear):
                layer.weight.zero_()
                layer.bias.zero_()
        first, second, last = (m for m in q_net.crowd_net if isinstance(m, th.nn.Linear))
        first.weight[0, 14] = 1.0  # the first factor's scaled bin comes after the 14 values
        first.bias[0] = 1.0
        second.weight[0, 0] = 1.0
        last.weight[0, 0] = 1.0
    obs = np.random.default_rng(2).uniform(-1, 1, (6, 14)).astype(np.float32)
    obs[:, 4:12] = 0.0
    obs[:3, 6] = 1.0  # a box beside the target in the first three
    start = np.asarray(q_net.action_start)
    critic_alone = crowd_model(env)  # same seed: the same critic, no ranker trained
    critic_alone.q_net.load_state_dict(q_net.state_dict())
    acted_untrained, _ = model.predict(obs, deterministic=True)
    np.testing.assert_array_equal(acted_untrained, critic_alone.predict(obs, deterministic=True)[0])
    q_net.crowd_ready.fill_(True)
    acted, _ = model.predict(obs, deterministic=True)
    with th.no_grad():
        proposals = q_net.crowd_proposals(th.as_tensor(obs)).numpy()
    assert proposals.shape == (6, 8, 6)
    for i in range(6):
        expected = proposals[i, 0] if i >= 3 else proposals[i, np.argmax(proposals[i, :, 0])]
        np.testing.assert_array_equal(acted[i] - start, expected)
    # Its proposals are the critic's 8 best aimed starts, best first.
    with th.no_grad():
        pool = q_net.starts_module(
            q_net.extract_features(th.as_tensor(obs[:1]), q_net.features_extractor),
            q_net.act_search[0],
        )
        values = q_net.critic_values(th.as_tensor(obs[:1]).expand(pool.shape[1], -1), pool[0])
    np.testing.assert_array_equal(
        proposals[0], pool[0, values.argsort(descending=True)[:8]].numpy()
    )
    env.close()


def test_crowd_ranker_with_the_critics_value_ranks_by_it_when_told_to():
    """A ranker that takes the critic's value, its weights hand-set to read that input alone,
    picks the critic's best proposal; with the value's weight negated, its worst."""
    env = gym.make("sb3_toss/Toss-v0", observe_neighbours=True)
    model = crowd_model(env, value=True)
    q_net = model.q_net
    q_net.crowd_ready.fill_(True)
    first, second, last = (m for m in q_net.crowd_net if isinstance(m, th.nn.Linear))
    obs = np.random.default_rng(5).uniform(-1, 1, (4, 14)).astype(np.float32)
    obs[:, 4:12] = 0.0
    obs[:, 6] = 1.0  # a box beside the target
    start = np.asarray(q_net.action_start)
    with th.no_grad():
        proposals = q_net.crowd_proposals(th.as_tensor(obs)).numpy()
    for sign, pick in ((1.0, 0), (-1.0, -1)):
        with th.no_grad():
            for layer in (first, second, last):
                layer.weight.zero_()
                layer.bias.zero_()
            first.weight[0, -1] = sign  # the value's logit is the last input
            first.bias[0] = 20.0 if sign < 0 else 0.0  # keep the ReLU open
            second.weight[0, 0] = 1.0
            last.weight[0, 0] = 1.0
        acted, _ = model.predict(obs, deterministic=True)
        np.testing.assert_array_equal(acted - start, proposals[:, pick])
    env.close()


@pytest.mark.parametrize("value", [False, True])
def test_crowd_ranker_learns_a_label_that_couples_the_cells_and_the_action(value):
    """In slot exactly when (a box stands left of the target) == (the first bin is in its
    upper half): the ranker fits it from the buffer (>= 90% right on new rows, chance 50%),
    and the critic's weights do not move (also when the ranker reads the critic's value)."""
    env = gym.make("sb3_toss/Toss-v0", observe_neighbours=True)
    model = crowd_model(env, value=value)
    model.crowd_training = True
    model._setup_learn(1)
    rng = np.random.default_rng(0)

    def rows(n: int):
        obs = rng.uniform(-1, 1, (n, 14)).astype(np.float32)
        obs[:, 4:12] = rng.integers(0, 2, (n, 8))
        bins = np.stack([rng.integers(k, size=n) for k in NVEC], 1)
        label = (obs[:, 7] == 1) == (bins[:, 0] >= 14)
        return obs, bins, label.astype(np.float32)

    obs, bins, label = rows(3000)
    for o, b, y in zip(obs, bins, label, strict=True):
        info = {"released": True, "d_z": SHELF_HEIGHT + 0.02, "landing_s": 0.5, "d_x": 0.0,
                "dx_signed": 0.0, "dy_signed": 0.0, "in_slot": bool(y)}  # fmt: skip
        model.replay_buffer.add(o[None], o[None], b[None], np.zeros(1), np.zeros(1), [info])
    critic = [p.detach().clone() for n, p in model.q_net.named_parameters() if "crowd" not in n]
    model.train(gradient_steps=3000, batch_size=64)
    assert bool(model.q_net.crowd_ready)
    after = [p for n, p in model.q_net.named_parameters() if "crowd" not in n]
    assert all(th.equal(a, b) for a, b in zip(critic, after, strict=True))
    test_obs, test_bins, test_label = rows(1000)
    with th.no_grad():
        logits = model.q_net.crowd_logits(th.as_tensor(test_obs), th.as_tensor(test_bins)[:, None])
    assert ((logits[:, 0].numpy() > 0) == (test_label > 0.5)).mean() >= 0.9
    env.close()


@pytest.mark.parametrize(
    "value, touch, pick",
    [
        (False, False, "ranker"),
        (True, False, "ranker"),
        (True, True, "ranker"),
        (True, True, "touch"),
    ],
)
def test_crowd_ranker_saves_and_loads_safely_with_identical_actions(tmp_path, value, touch, pick):
    env = gym.make(
        "sb3_toss/Toss-v0", neighbours=True, fill=0.5, observe_neighbours=True, cell_hits=touch
    )
    model = crowd_model(env, value=value, touch=touch, pick=pick)
    if touch:  # a main stage first, where the touch head learns
        model.learn(64)
        assert model.touch_optimizer.state_dict()["state"][0]["step"] > 0
    model.crowd_training = True
    model.learn(64)
    assert bool(model.q_net.crowd_ready)
    obs = np.random.default_rng(3).uniform(-1, 1, (16, 14)).astype(np.float32)
    obs[:, 4:12] = np.random.default_rng(4).integers(-1, 2, (16, 8))
    acted, _ = model.predict(obs, deterministic=True)
    model.save(tmp_path / "crowd.zip")
    loaded = load_toss_model(tmp_path / "crowd.zip")
    assert loaded.q_net.crowd == {
        "k": 8, "net_arch": [32, 32], "cells": [4, 12], "value": value, "touch": touch,
        "pick": pick, "playbook": None, "diagonal": False, "open": False,
    }  # fmt: skip
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], acted)
    if touch:  # the touch head's optimizer too, for a run that continues
        saved = model.touch_optimizer.state_dict()["state"]
        for key, state in loaded.touch_optimizer.state_dict()["state"].items():
            assert th.equal(state["exp_avg"], saved[key]["exp_avg"])
    np.testing.assert_array_equal(
        BranchingDQN.load(tmp_path / "crowd.zip").predict(obs, deterministic=True)[0], acted
    )
    env.close()


def _touch_rows(rng: np.random.Generator, n: int):
    """Tosses in the open container whose cells' labels depend on the action and the
    observation: the cell nearer the arm (the second) is met in flight exactly when the first
    bin is in its upper half, the cell beyond the slot (the seventh) is slid 2 cm into on the
    shelf exactly when the grasp's first value is positive, the first cell is outside the
    grid."""
    obs = rng.uniform(-1, 1, (n, 14)).astype(np.float32)
    obs[:, 4:12] = 0.0
    bins = np.stack([rng.integers(k, size=n) for k in NVEC], 1)
    hits = np.full((n, 16), -0.05, np.float32)
    hits[:, 1] = np.where(bins[:, 0] >= 14, 0.01, -0.01)
    hits[:, 8 + 6] = np.where(obs[:, 0] > 0, 0.02, 0.005)
    hits[:, [0, 8]] = np.nan
    return obs, bins, hits


def _fill_touch_buffer(model: BranchingDQN, rows) -> None:
    for o, b, h in zip(*rows, strict=True):
        info = {"released": True, "d_z": SHELF_HEIGHT + 0.02, "landing_s": 0.5, "d_x": 0.0,
                "dx_signed": 0.0, "dy_signed": 0.0, "in_slot": bool(h[1] < 0), "cell_hits": h}  # fmt: skip
        model.replay_buffer.add(o[None], o[None], b[None], np.zeros(1), np.zeros(1), [info])


def test_touch_head_learns_the_cells_beside_the_critic_without_moving_it():
    """Every gradient step of the main stage also steps the touch head, on the same
    minibatch, and the critic trains exactly as it does without a touch head (bit for bit).
    The head fits which cells each toss reached into (>= 90% right on new rows for both
    labelled cells, chance 50%); the cell outside the grid is left out."""
    env = gym.make("sb3_toss/Toss-v0", observe_neighbours=True)
    rows = _touch_rows(np.random.default_rng(0), 3000)
    models = {}
    for touch in (False, True):
        model = crowd_model(env, touch=touch)
        model._setup_learn(1)
        _fill_touch_buffer(model, rows)
        np.random.seed(0)  # noqa: NPY002 - SB3's buffers sample from NumPy's global generator
        model.train(gradient_steps=50, batch_size=64)
        models[touch] = model
    plain, touching = (dict(models[t].q_net.named_parameters()) for t in (False, True))
    assert set(touching) - set(plain) == {n for n in touching if n.startswith("touch_net.")}
    assert all(th.equal(plain[n], touching[n]) for n in plain if not n.startswith("crowd_net."))
    model = models[True]
    assert model.touch_optimizer.state_dict()["state"][0]["step"] == 50
    # The touch head's own steps alone, as training takes them, until it has seen the rows.
    for _ in range(3000):
        loss = model._touch_loss(model.replay_buffer.sample(64))
        model.touch_optimizer.zero_grad()
        loss.backward()
        model.touch_optimizer.step()
    assert th.isfinite(loss)  # the NaN depths of the cell outside the grid are left out
    obs, bins, hits = _touch_rows(np.random.default_rng(1), 1000)
    with th.no_grad():
        logits = model.q_net.touch_logits(th.as_tensor(obs), th.as_tensor(bins)[:, None])
    predicted = logits[:, 0].numpy() > 0
    assert (predicted[:, 1] == (hits[:, 1] > 0)).mean() >= 0.9
    assert (predicted[:, 8 + 6] == (hits[:, 8 + 6] > 0.01)).mean() >= 0.9
    env.close()


def test_crowd_ranker_reads_the_touch_heads_opinion_of_the_boxed_cells():
    """A ranker whose weights read only the touch input, how likely the toss is to meet none
    of the cells that hold a box (the sum of log(1 - p) over them), picks the proposal the
    touch head rates clearest of those cells, and the cells without a box do not count."""
    env = gym.make("sb3_toss/Toss-v0", observe_neighbours=True)
    model = crowd_model(env, touch=True)
    q_net = model.q_net
    q_net.crowd_ready.fill_(True)
    obs = np.random.default_rng(6).uniform(-1, 1, (5, 14)).astype(np.float32)
    obs[:, 4:12] = 0.0
    obs[:, 5] = 1.0  # a box in the cell nearer the arm
    obs[:, 10] = -1.0  # a wall beyond the slot
    first, second, last = (m for m in q_net.crowd_net if isinstance(m, th.nn.Linear))
    with th.no_grad():
        for layer in (first, second, last):
            layer.weight.zero_()
            layer.bias.zero_()
        first.weight[0, -17] = 1.0  # the clear-of-boxes input, before the 16 cell logits
        first.bias[0] = 100.0  # keep the ReLU open
        second.weight[0, 0] = 1.0
        last.weight[0, 0] = 1.0
        proposals = q_net.crowd_proposals(th.as_tensor(obs))
        touch = q_net.touch_logits(th.as_tensor(obs), proposals)
    clear = (th.nn.functional.logsigmoid(-touch[..., [1, 9]])).sum(-1).numpy()
    acted, _ = model.predict(obs, deterministic=True)
    start = np.asarray(q_net.action_start)
    for i in range(5):
        np.testing.assert_array_equal(acted[i] - start, proposals[i, np.argmax(clear[i])].numpy())
    env.close()


@pytest.mark.parametrize(
    "crowd, message",
    [
        ({"k": 0}, "crowd k=0 must be a positive integer"),
        ({"net_arch": [0]}, "crowd net_arch=\\[0\\]"),
        ({"cells": [4, 20]}, "crowd cells=\\[4, 20\\]"),
        ({"size": 3}, "expected a dict with keys among"),
        ({"value": "yes"}, "crowd value='yes' must be true or false"),
        ({"touch": 1}, "crowd touch=1 must be true or false"),
        ({"touch": True, "cells": [4, 10]}, "touch=True needs the eight cells"),
        ({"pick": "best"}, "crowd pick='best': expected one of"),
        ({"pick": "touch"}, "crowd pick='touch' needs the touch head"),
        ({"playbook": [4]}, "crowd playbook=\\[4\\]: expected the grid's"),
        ({"playbook": [4, 5], "cells": [4, 10]}, "playbook needs the eight cells"),
    ],
)
def test_crowd_ranker_options_are_checked(crowd, message):
    env = gym.make("sb3_toss/Toss-v0", observe_neighbours=True)
    with pytest.raises(UsageError, match=message):
        crowd_model(env, **crowd)
    with pytest.raises(UsageError, match="needs landing"):
        BranchingDQN("MlpPolicy", env, device="cpu", policy_kwargs={"head": "critic", "crowd": {}})
    with pytest.raises(UsageError, match="crowd_training=True needs a crowd ranker"):
        BranchingDQN(
            "MlpPolicy", env, device="cpu", crowd_training=True,
            replay_buffer_class=LandingReplayBuffer, policy_kwargs=landing_kwargs(),
        )  # fmt: skip
    env.close()


def test_training_search_screens_in_bfloat16_and_keeps_the_full_searchs_choice(monkeypatch):
    """On a CPU with fast bfloat16 a training-time search values its starts in bfloat16, keeps
    the best 64 and takes their float32 values; its choice is the full search's. Acting
    searches every start in float32, as before."""
    from sb3_toss.bdqn import policies

    env = gym.make("sb3_toss/Toss-v0")
    model = small_landing_model(env, candidates=1024, n_critics=3)
    q_net = model.q_net
    obs = th.as_tensor(np.random.default_rng(4).uniform(-1, 1, (48, 6)), dtype=th.float32)
    with th.no_grad():
        # Outputs that differ between actions as a trained critic's do (an untrained one's
        # values are all about the same).
        for last in [q_net.heads, *(critic[-1] for critic in q_net.more_critics)]:
            last.weight.mul_(20.0)
        features = q_net.extract_features(obs, q_net.features_extractor)
        start = q_net.starts_module(features, 1024)
        full = q_net._critic(features, start)
        monkeypatch.setattr(policies, "FAST_BFLOAT16", True)
        kept, values = q_net._values(features, start, screen=True)
        # The kept starts are 64 of the 1024, with their float32 values.
        assert kept.shape == (48, policies.SCREEN_KEEP, 6)
        np.testing.assert_array_equal(values.numpy(), q_net._critic(features, kept).numpy())
        # What it keeps is as good as the best of all, up to bfloat16's rounding...
        ratio = values.max(dim=1).values / full.max(dim=1).values
        assert (ratio > 0.97).all() and (ratio == 1).float().mean() > 0.9
        # ...and the 64 kept are among the best in float32 too, not any 64.
        assert (values.mean(dim=1) > full.quantile(0.9, dim=1)).all()
        screened = q_net.critic_values(obs, q_net.critic_greedy(obs))
        acting = q_net.critic_greedy(obs, *q_net.act_search, acting=True)
        monkeypatch.setattr(policies, "FAST_BFLOAT16", False)
        assert (screened / q_net.critic_values(obs, q_net.critic_greedy(obs)) > 0.97).all()
        np.testing.assert_array_equal(
            acting.numpy(), q_net.critic_greedy(obs, *q_net.act_search, acting=True).numpy()
        )
    env.close()


def test_training_search_screens_with_the_first_critic_elsewhere(monkeypatch):
    """Without fast bfloat16 an ensemble's training-time search values its starts with the
    first critic alone, keeps its best 64 and takes the ensemble's values of them; a single
    critic searches every start."""
    from sb3_toss.bdqn import policies

    monkeypatch.setattr(policies, "FAST_BFLOAT16", False)
    env = gym.make("sb3_toss/Toss-v0")
    model = small_landing_model(env, candidates=1024, n_critics=3)
    q_net = model.q_net
    obs = th.as_tensor(np.random.default_rng(5).uniform(-1, 1, (48, 6)), dtype=th.float32)
    with th.no_grad():
        # Critics that agree as trained ones do: the others are the first one, perturbed.
        first = [*q_net.torso, q_net.heads]
        linear = [m for m in first if isinstance(m, th.nn.Linear)]
        for critic in q_net.more_critics:
            others = [m for m in critic if isinstance(m, th.nn.Linear)]
            for mine, theirs in zip(linear, others, strict=True):
                theirs.weight.copy_(mine.weight * (1 + 0.05 * th.randn_like(mine.weight)))
                theirs.bias.copy_(mine.bias)
        for last in [q_net.heads, *(critic[-1] for critic in q_net.more_critics)]:
            last.weight.mul_(20.0)
        features = q_net.extract_features(obs, q_net.features_extractor)
        start = q_net.starts_module(features, 1024)
        full = q_net._critic(features, start)
        kept, values = q_net._values(features, start, screen=True)
        assert kept.shape == (48, policies.SCREEN_KEEP, 6)
        np.testing.assert_array_equal(values.numpy(), q_net._critic(features, kept).numpy())
        # The 64 kept are the first critic's best...
        rough = q_net._critic(features, start, first=True)
        best = rough.topk(policies.SCREEN_KEEP, dim=1).values
        np.testing.assert_allclose(
            q_net._critic(features, kept, first=True).sort(dim=1).values.numpy(),
            best.sort(dim=1).values.numpy(),
            rtol=1e-5,
        )
        # ...and, where the critics agree, the best of all is nearly always among them.
        ratio = values.max(dim=1).values / full.max(dim=1).values
        assert (ratio > 0.9).all() and (ratio == 1).float().mean() > 0.8
        # Acting searches every start.
        assert q_net._values(features, start)[0].shape == (48, 1024, 6)

    single = small_landing_model(env, candidates=1024, n_critics=1).q_net
    with th.no_grad():
        features = single.extract_features(obs, single.features_extractor)
        start = single.starts_module(features, 1024)
        assert single._values(features, start, screen=True)[0].shape == (48, 1024, 6)
    env.close()
