"""The fast toss: the hand alone along the arm's kinematics, against the full arm."""

import math

import gymnasium as gym
import numpy as np
import pytest

from sb3_toss.envs import kinematics as K
from sb3_toss.envs import robot
from sb3_toss.envs.arrangement import Simulator
from sb3_toss.envs.place import execute_place, grasp_forward
from sb3_toss.envs.robot import GraspState, Hand, swing
from sb3_toss.envs.scene import World
from sb3_toss.envs.toss import PATH_BLOCKED, execute_toss
from sb3_toss.envs.toss_env import TossEnv
from sb3_toss.objects import get_object

O1 = get_object("O1")
DT = 1.0 / 240.0


def _swing_of(world: World) -> K.SwingProfile:
    arm = world.arm
    q1 = arm.aim(world.grid.slot_center(1, 2))
    return swing(
        arm.configuration(q1, np.radians([-150.0, 90.0, -20.0])),
        arm.configuration(q1, np.radians([-100.0, 60.0, -50.0])),
    )


@pytest.fixture(scope="module")
def hand_world():
    w = World(O1, arm="hand")
    yield w
    w.close()


# --------------------------------------------------------------------------- kinematics


def test_sample_many_is_sample_at_every_time_including_the_breakpoints():
    p = swing(
        np.array([0.3, -2.6, 1.5, -0.4, -1.57, 1.9]), np.array([0.3, -1.9, 1.1, -0.8, -1.57, 1.9])
    )
    t_acc = p.path_speed / p.path_acceleration
    times = np.concatenate(
        [np.linspace(0.0, p.stop_time + 0.1, 101), [t_acc, p.release_time, p.stop_time]]
    )
    q, qd = p.sample_many(times)
    for i, t in enumerate(times):
        q_one, qd_one = p.sample(float(t))
        np.testing.assert_allclose(q[i], q_one, atol=1e-12)
        np.testing.assert_allclose(qd[i], qd_one, atol=1e-12)


def test_swing_frames_are_forward_kinematics_row_by_row():
    p = swing(
        np.array([-0.4, -2.6, 1.5, -0.4, -1.57, 1.17]),
        np.array([-0.4, -1.9, 1.1, -0.8, -1.57, 1.17]),
    )
    q, qd = p.sample_many(np.linspace(0.0, p.stop_time, 40))
    base, yaw = (0.1, -0.2, 0.4), math.pi
    pos, rot, lin, ang, quat = K.swing_frames(q, qd, base, yaw)
    world = np.eye(4)
    world[:3, :3] = [
        [math.cos(yaw), -math.sin(yaw), 0],
        [math.sin(yaw), math.cos(yaw), 0],
        [0, 0, 1],
    ]
    world[:3, 3] = base
    eps = 1e-6
    for i in range(len(q)):
        t = world @ K.forward_kinematics(q[i])
        np.testing.assert_allclose(pos[i], t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(rot[i], t[:3, :3], atol=1e-12)
        # The quaternion is the rotation's (x, y, z, w), unit length.
        x, y, z, w = quat[i]
        from_quat = np.array(
            [
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ]
        )
        np.testing.assert_allclose(from_quat, rot[i], atol=1e-12)
        # Velocities against central differences of the forward kinematics.
        ahead = world @ K.forward_kinematics(q[i] + eps * qd[i])
        behind = world @ K.forward_kinematics(q[i] - eps * qd[i])
        np.testing.assert_allclose(lin[i], (ahead[:3, 3] - behind[:3, 3]) / (2 * eps), atol=1e-6)
        spin = (ahead[:3, :3] - behind[:3, :3]) / (2 * eps) @ t[:3, :3].T
        np.testing.assert_allclose(ang[i], [spin[2, 1], spin[0, 2], spin[1, 0]], atol=1e-6)


def test_swing_frames_refuse_a_moving_joint_1():
    q = np.zeros((2, 6))
    qd = np.zeros((2, 6))
    qd[1, 0] = 0.1
    with pytest.raises(ValueError, match="joints 1, 5 and 6"):
        K.swing_frames(q, qd)


def test_rotation_quaternions_of_the_four_branches():
    # One rotation for each largest pivot: identity (w) and half turns about x, y and z.
    rots = np.array(
        [
            np.eye(3),
            np.diag([1.0, -1.0, -1.0]),
            np.diag([-1.0, 1.0, -1.0]),
            np.diag([-1.0, -1.0, 1.0]),
        ]
    )
    got = K.rotation_quaternions(rots)
    want = np.array([[0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0]], dtype=float)
    np.testing.assert_allclose(np.abs(got), want, atol=1e-12)


# --------------------------------------------------------------------------- the hand


def test_the_hand_follows_the_arm_kinematics_one_step_ahead(hand_world):
    # With nothing in the hand, the housing ends each step where the arm's forward
    # kinematics put the grasp point at the set-point one step ahead (the motors' lead).
    world = hand_world
    world.reset()
    profile = _swing_of(world)
    arm = world.arm
    arm.reset(profile.q_start, finger_half=O1.depth / 2 + 0.001)
    times = np.arange(1, 41) * DT
    advance = arm.follow(profile, times)
    done = 0
    for k in (1, 10, 40):
        advance(done, k - done)
        done = k
        q, qd = profile.sample(times[k - 1])
        want, _ = grasp_forward(q + robot.TRACKING_LEAD_STEPS * DT * qd, arm.base, arm.yaw)
        got, _ = arm.grasp_pose()
        np.testing.assert_allclose(got, want, atol=2e-4)


def test_the_hand_leaves_once_the_box_is_clear(hand_world):
    world = hand_world
    profile = _swing_of(world)
    grasp = GraspState(0.0, 0.04, 0.0, O1.depth - 0.006)
    start, release = profile.q_start[1:4], profile.q_release[1:4]
    out = execute_toss(world, (1, 2), grasp, start, release, world.reset())
    assert out.released
    for body in (world.arm.palm, *world.arm.fingers):
        np.testing.assert_allclose(world.sim.pose(body)[0], robot.HAND_PARK)


def test_a_hand_world_cannot_place(hand_world):
    grasp = GraspState(0.0, 0.04, 0.0, O1.depth - 0.006)
    with pytest.raises(ValueError, match="full arm"):
        execute_place(hand_world, (1, 2), grasp, hand_world.reset())


def test_the_hand_shares_the_arm_geometry(hand_world):
    full = World(O1)
    try:
        target = np.array([0.5, 0.1])
        assert hand_world.arm.aim(target) == full.arm.aim(target)
        np.testing.assert_array_equal(
            hand_world.arm.configuration(0.2, np.array([-2.0, 1.0, -0.5])),
            full.arm.configuration(0.2, np.array([-2.0, 1.0, -0.5])),
        )
    finally:
        full.close()


@pytest.mark.parametrize(
    "kwargs, named",
    [
        ({"arm": "half"}, "arm='half'"),
        ({"max_boxes": 21}, "max_boxes=21"),
        ({"max_boxes": -1}, "max_boxes=-1"),
    ],
)
def test_bad_world_settings_raise_naming_them(kwargs, named):
    with pytest.raises(ValueError, match=named.replace("(", r"\(")):
        World(O1, **kwargs)


def test_a_world_with_few_boxes_refuses_a_fuller_grid():
    w = World(O1, arm="hand", max_boxes=4)
    try:
        occ = np.zeros((4, 5), dtype=bool)
        occ[0, :] = True
        with pytest.raises(ValueError, match="5 occupied slots: this world has 4 boxes"):
            w.reset(occ)
    finally:
        w.close()


def test_toss_env_arm_setting():
    with pytest.raises(ValueError, match="arm='half'"):
        TossEnv(arm="half")
    env = gym.make("sb3_toss/Toss-v0", arm="full")
    try:
        assert env.unwrapped.world.arm_model == "full"
    finally:
        env.close()
    env = gym.make("sb3_toss/Toss-v0")
    try:
        assert isinstance(env.unwrapped.world.arm, Hand)
    finally:
        env.close()


def test_simulator_tosses_with_the_hand_and_places_with_the_arm():
    class Straight:
        def angles(self, obj, grid, slot, grasp, occupancy=None):
            return np.radians([-150.0, 90.0, -20.0]), np.radians([-100.0, 60.0, -50.0])

    sim = Simulator(O1, Straight())
    try:
        occ = np.zeros((4, 5), dtype=bool)
        occ[1, 1] = True
        grasp = GraspState(0.0, 0.04, 0.0, O1.depth - 0.006)
        pt = sim.place(occ, (1, 2), grasp, "PT")
        pp = sim.place(occ, (2, 2), grasp, "PP")
        assert pt.mode == "PT" and pp.mode == "PP"
        assert isinstance(sim.toss_world.arm, Hand)
        assert sim.world.arm_model == "full"
        # The toss world held the same neighbour as the placement world.
        assert sim.toss_world.occupancy[1, 1] and sim.toss_world.occupancy.sum() == 1
    finally:
        sim.close()
    with pytest.raises(ValueError, match="arm='half'"):
        Simulator(O1, None, arm="half")


# --------------------------------------------------------------------------- fidelity


def _paired_tosses(n: int, seed: int) -> tuple[list[dict], list[dict]]:
    out = []
    for arm in ("hand", "full"):
        env = gym.make("sb3_toss/Toss-v0", arm=arm)
        infos = []
        try:
            for i in range(n):
                env.reset(seed=seed + i)
                env.action_space.seed(seed + i)
                infos.append(env.step(env.action_space.sample())[4])
        finally:
            env.close()
        out.append(infos)
    return out[0], out[1]


def test_fast_toss_releases_as_the_full_arm_does():
    # 40 paired tosses (the benchmark runs 1,000): the same release outcome in at least
    # 37, and release velocities within 3% on average where neither slipped.
    hand, full = _paired_tosses(40, seed=100)
    same = sum(
        (h["released"], h["failure"]) == (f["released"], f["failure"])
        for h, f in zip(hand, full, strict=True)
    )
    assert same >= 37
    errors = []
    for h, f in zip(hand, full, strict=True):
        if "slipped" in h["failure"] or "slipped" in f["failure"]:
            continue
        if PATH_BLOCKED in (h["failure"], f["failure"]):
            continue  # never swung
        vh = np.array([h[f"release_v{a}"] for a in "xyz"])
        vf = np.array([f[f"release_v{a}"] for a in "xyz"])
        errors.append(np.linalg.norm(vh - vf) / np.linalg.norm(vf))
    assert len(errors) >= 25
    assert np.mean(errors) < 0.03
