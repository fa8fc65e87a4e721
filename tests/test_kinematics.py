"""UR5e kinematics: the URDF in PyBullet and ``forward_kinematics`` against an independent
standard-DH product written here; the swing time law and the rest-to-rest move time against
hand-computed values; the URDF's link masses against the DH table."""

import math
import xml.etree.ElementTree as ET
from importlib import resources

import numpy as np
import pytest

from sb3_toss.envs import kinematics as K
from sb3_toss.envs.robot import Arm
from sb3_toss.envs.sim import Sim

# UR5e DH table (Universal Robots), typed in again on purpose: the reference below must not
# share a single number with the code under test.
D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
MASSES = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
TOOL0_AT_ZERO = np.array([-0.8172, -0.2329, 0.0628])  # base frame, q = 0

V_MAX, A_MAX = math.pi, 10.0  # UR5e 180 deg/s; the acceleration limit kinematics.py chose


def dh_reference(q) -> np.ndarray:
    """Base -> flange transform: product of Rz(theta) Tz(d) Tx(a) Rx(alpha), one per joint."""
    t = np.eye(4)
    for theta, d, a, alpha in zip(q, D, A, ALPHA, strict=True):
        rz = np.array(
            [
                [math.cos(theta), -math.sin(theta), 0, 0],
                [math.sin(theta), math.cos(theta), 0, 0],
                [0, 0, 1, 0],
                [0, 0, 0, 1],
            ]
        )
        tz = np.eye(4)
        tz[2, 3] = d
        tx = np.eye(4)
        tx[0, 3] = a
        rx = np.array(
            [
                [1, 0, 0, 0],
                [0, math.cos(alpha), -math.sin(alpha), 0],
                [0, math.sin(alpha), math.cos(alpha), 0],
                [0, 0, 0, 1],
            ]
        )
        t = t @ rz @ tz @ tx @ rx
    return t


def base_transform(position, yaw) -> np.ndarray:
    t = np.eye(4)
    c, s = math.cos(yaw), math.sin(yaw)
    t[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    t[:3, 3] = position
    return t


def random_qs(n: int = 20, seed: int = 7) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-math.pi, math.pi, size=(n, 6))


# --------------------------------------------------------------------------- DH reference


def test_reference_dh_gives_the_published_tool0_at_zero():
    np.testing.assert_allclose(dh_reference(np.zeros(6))[:3, 3], TOOL0_AT_ZERO, atol=1e-4)


def test_reference_dh_hand_computed_elbow_up():
    # q2 = -pi/2 points the upper arm straight up: a2 and a3 add to the height, the wrist
    # offsets d4 (lateral) and d5 / d6 then follow. Worked out by hand from the DH table.
    q = np.array([0.0, -math.pi / 2, 0.0, 0.0, 0.0, 0.0])
    p = dh_reference(q)[:3, 3]
    np.testing.assert_allclose(p, [-0.0997, -0.2329, 0.1625 + 0.425 + 0.3922], atol=1e-9)


# --------------------------------------------------------------------------- URDF in PyBullet


@pytest.fixture(scope="module")
def placed_arm():
    """An arm at an arbitrary base position and yaw (not World's), in its own client."""
    sim = Sim()
    position, yaw = (0.3, -0.2, 0.4), 0.7
    arm = Arm(sim, position, yaw=yaw)
    yield sim, arm, base_transform(position, yaw)
    sim.close()


def test_link_indices_name_tool0():
    sim = Sim()
    try:
        arm = Arm(sim, (0.0, 0.0, 0.0))
        names = sim.joint_names(arm.body)
    finally:
        sim.close()
    assert names[:6] == [f"joint{i}" for i in range(1, 7)]
    assert names[6] == "tool0_joint"  # link index 6 is tool0, the flange


def _urdf_tool0(sim, arm, q) -> tuple[np.ndarray, np.ndarray]:
    sim.reset_joints(arm.body, range(6), q)
    pos, orn = sim.link_pose(arm.body, 6)
    return pos, sim.rotation(orn)


def test_urdf_tool0_at_zero_in_world(placed_arm):
    sim, arm, base = placed_arm
    pos, _ = _urdf_tool0(sim, arm, np.zeros(6))
    expected = base @ np.append(TOOL0_AT_ZERO, 1.0)
    np.testing.assert_allclose(pos, expected[:3], atol=1e-3)


def test_urdf_tool0_at_zero_in_world_frame_of_the_scene():
    # World puts the base at (0, 0, 0.40) with yaw pi: x and y flip sign.
    sim = Sim()
    try:
        arm = Arm(sim, (0.0, 0.0, 0.40), yaw=math.pi)
        pos, _ = _urdf_tool0(sim, arm, np.zeros(6))
    finally:
        sim.close()
    np.testing.assert_allclose(pos, [0.8172, 0.2329, 0.4628], atol=1e-3)


@pytest.mark.parametrize("i", range(20))
def test_urdf_tool0_matches_dh_at_random_q(placed_arm, i):
    sim, arm, base = placed_arm
    q = random_qs()[i]
    pos, rot = _urdf_tool0(sim, arm, q)
    expected = base @ dh_reference(q)
    np.testing.assert_allclose(pos, expected[:3, 3], atol=1e-3)
    # The flange frame itself (not only its origin) is the DH frame 6.
    np.testing.assert_allclose(rot, expected[:3, :3], atol=1e-3)


@pytest.mark.parametrize("q", [np.zeros(6), *random_qs(20, seed=11)])
def test_forward_kinematics_matches_reference(q):
    np.testing.assert_allclose(K.forward_kinematics(q), dh_reference(q), atol=1e-12)


def test_forward_kinematics_tool_offset_extends_along_tool_z():
    q = random_qs(1, seed=3)[0]
    ref = dh_reference(q)
    t = K.forward_kinematics(q, tool_offset=0.2)
    np.testing.assert_allclose(t[:3, :3], ref[:3, :3], atol=1e-12)
    np.testing.assert_allclose(t[:3, 3], ref[:3, 3] + 0.2 * ref[:3, 2], atol=1e-12)


# --------------------------------------------------------------------------- URDF masses


def _urdf_root():
    path = resources.files("sb3_toss.envs") / "assets" / "ur5e_2f140.urdf"
    return ET.fromstring(path.read_text(encoding="utf-8"))


def test_urdf_link_masses_are_the_dh_table_masses():
    links = {link.get("name"): link for link in _urdf_root().iter("link")}
    for i, mass in enumerate(MASSES, start=1):
        inertial = links[f"link{i}"].find("inertial")
        assert inertial is not None, f"link{i} has no <inertial> (PyBullet would make it 1 kg)"
        assert float(inertial.find("mass").get("value")) == pytest.approx(mass, abs=1e-9)


def test_every_urdf_link_has_an_inertial():
    missing = [
        link.get("name") for link in _urdf_root().iter("link") if link.find("inertial") is None
    ]
    assert missing == []


def test_urdf_arm_joint_limits():
    joints = {j.get("name"): j for j in _urdf_root().iter("joint")}
    for i, effort in enumerate((150, 150, 150, 28, 28, 28), start=1):
        limit = joints[f"joint{i}"].find("limit")
        assert float(limit.get("velocity")) == pytest.approx(math.pi, abs=1e-6)
        assert float(limit.get("effort")) == pytest.approx(effort)
    assert float(joints["joint3"].find("limit").get("upper")) == pytest.approx(math.pi, abs=1e-6)


# --------------------------------------------------------------------------- swing profile


def _profile(span_deg: float) -> K.SwingProfile:
    """A swing of joints 2-4 whose largest joint span is ``span_deg``."""
    q0 = np.radians([10.0, -140.0, 90.0, -40.0, -90.0, 30.0])
    delta = np.radians([0.0, span_deg, -0.6 * span_deg, 0.25 * span_deg, 0.0, 0.0])
    return K.SwingProfile(q0, q0 + delta, V_MAX, A_MAX)


SPANS_DEG = (5.0, 20.0, 28.0, 29.0, 40.0, 90.0)


@pytest.mark.parametrize("span_deg", SPANS_DEG)
def test_swing_passes_release_angles_at_speed_at_the_planned_time(span_deg):
    p = _profile(span_deg)
    span = math.radians(span_deg)
    # Hand-computed: accelerate at A_MAX from rest; the release speed is the smaller of the
    # speed limit and sqrt(2 A_MAX span) (the span covered while still accelerating).
    speed = min(V_MAX, math.sqrt(2 * A_MAX * span))
    if speed < V_MAX:
        t_release = math.sqrt(2 * span / A_MAX)
    else:
        t_acc = V_MAX / A_MAX
        t_release = t_acc + (span - 0.5 * A_MAX * t_acc**2) / V_MAX
    assert p.release_time == pytest.approx(t_release, rel=1e-9)
    assert p.stop_time == pytest.approx(t_release + speed / A_MAX, rel=1e-9)
    q, qd = p.sample(p.release_time)
    np.testing.assert_allclose(q, p.q_release, atol=1e-9)
    assert np.max(np.abs(qd)) == pytest.approx(speed, rel=1e-9)
    # Velocity along the swing direction, every joint in proportion.
    np.testing.assert_allclose(qd, speed * (p.q_release - p.q_start) / span, atol=1e-9)


def test_swing_reaches_the_speed_limit_only_beyond_the_hand_computed_span():
    # sqrt(2 * 10 * span) = pi at span = pi^2 / 20 = 0.4935 rad = 28.27 deg.
    assert np.max(np.abs(_profile(28.0).sample(_profile(28.0).release_time)[1])) < V_MAX
    assert np.max(np.abs(_profile(29.0).sample(_profile(29.0).release_time)[1])) == pytest.approx(
        V_MAX
    )


@pytest.mark.parametrize("span_deg", SPANS_DEG)
def test_swing_respects_speed_and_acceleration_limits(span_deg):
    p = _profile(span_deg)
    dt = 1e-4
    ts = np.arange(0.0, p.stop_time + 0.05, dt)
    qs, qds = zip(*(p.sample(t) for t in ts), strict=True)
    qs, qds = np.array(qs), np.array(qds)
    assert np.max(np.abs(qds)) <= V_MAX * (1 + 1e-9)
    acc = np.diff(qds, axis=0) / dt
    assert np.max(np.abs(acc)) <= A_MAX * (1 + 1e-6)
    # Positions are the integral of the velocities (no jumps between the phases).
    np.testing.assert_allclose(np.diff(qs, axis=0) / dt, 0.5 * (qds[1:] + qds[:-1]), atol=1e-3)


@pytest.mark.parametrize("span_deg", SPANS_DEG)
def test_swing_starts_and_ends_at_rest(span_deg):
    p = _profile(span_deg)
    q, qd = p.sample(0.0)
    np.testing.assert_allclose(q, p.q_start, atol=1e-12)
    np.testing.assert_allclose(qd, 0.0, atol=1e-12)
    q_stop, qd_stop = p.sample(p.stop_time)
    np.testing.assert_allclose(qd_stop, 0.0, atol=1e-9)
    # Braking covers v^2 / (2 A_MAX) past the release angles, along the swing.
    speed = min(V_MAX, math.sqrt(2 * A_MAX * math.radians(span_deg)))
    overshoot = (p.q_release - p.q_start) / math.radians(span_deg) * speed**2 / (2 * A_MAX)
    np.testing.assert_allclose(q_stop, p.q_release + overshoot, atol=1e-9)
    # It stays there.
    q_late, qd_late = p.sample(p.stop_time + 1.0)
    np.testing.assert_allclose(q_late, q_stop, atol=1e-12)
    np.testing.assert_allclose(qd_late, 0.0, atol=1e-12)


def test_swing_moves_forward_the_whole_time_before_release():
    p = _profile(40.0)
    direction = p.q_release - p.q_start
    for t in np.linspace(1e-3, p.release_time, 50):
        assert p.sample(t)[1] @ direction > 0.0


def test_move_time_triangular_hand_computed():
    # 0.4 rad < V_MAX^2 / A_MAX = 0.987 rad: never reaches the speed limit,
    # T = 2 sqrt(0.4 / 10) = 0.4 s.
    q0 = np.zeros(6)
    q1 = np.array([0.0, 0.4, -0.1, 0.3, 0.0, 0.0])
    assert K.move_time(q0, q1, V_MAX, A_MAX) == pytest.approx(0.4, rel=1e-12)
    assert K.move_time(q1, q0, V_MAX, A_MAX) == pytest.approx(0.4, rel=1e-12)


def test_move_time_trapezoidal_hand_computed():
    # 2 rad: accelerate 0.314 s, cruise, brake 0.314 s: T = 2 / pi + pi / 10 = 0.95078 s.
    q0 = np.zeros(6)
    q1 = np.array([0.5, -2.0, 1.0, 0.0, 0.0, 0.0])
    assert K.move_time(q0, q1, V_MAX, A_MAX) == pytest.approx(2 / math.pi + math.pi / 10)
    assert K.move_time(q0, q1, V_MAX, A_MAX) == pytest.approx(0.950779, abs=1e-6)


def test_move_time_is_continuous_at_the_triangle_trapezoid_boundary():
    span = V_MAX**2 / A_MAX
    q0 = np.zeros(6)
    below = K.move_time(q0, np.full(6, span * (1 - 1e-9)), V_MAX, A_MAX)
    above = K.move_time(q0, np.full(6, span * (1 + 1e-9)), V_MAX, A_MAX)
    assert below == pytest.approx(above, rel=1e-6)
    assert below == pytest.approx(2 * V_MAX / A_MAX, rel=1e-6)  # 0.6283 s
    assert K.move_time(q0, q0, V_MAX, A_MAX) == 0.0


def test_module_limits_are_the_ur5e_figures():
    assert K.MAX_JOINT_SPEED == pytest.approx(math.pi)
    assert K.MAX_JOINT_ACCELERATION == pytest.approx(A_MAX)
    assert K.LINK_MASS == pytest.approx(MASSES)
