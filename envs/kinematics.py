"""UR5e kinematics and joint trajectories (numpy only, no physics)."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

# Universal Robots, "DH parameters for calculations of kinematics and dynamics" (UR5e):
# standard DH, metres and radians; masses in kg, centres of mass and principal inertias in
# each link's DH frame.
DH_D = (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996)
DH_A = (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASS = (3.761, 8.058, 2.846, 1.37, 1.3, 0.365)
LINK_COM = (
    (0.0, -0.02561, 0.00193),
    (0.2125, 0.0, 0.11336),
    (0.15, 0.0, 0.0265),
    (0.0, -0.0018, 0.01634),
    (0.0, 0.0018, 0.01634),
    (0.0, 0.0, -0.001159),
)
LINK_INERTIA = (
    (0.0084, 0.0064, 0.0084),
    (0.0078, 0.2100, 0.2100),
    (0.0016, 0.0462, 0.0462),
    (0.0016, 0.0016, 0.0009),
    (0.0016, 0.0016, 0.0009),
    (0.0001, 0.0001, 0.0001),
)
# UR5e technical specification: 180 deg/s on every joint, +-360 deg (the elbow +-180 deg as
# in ROS descriptions), torques 150/150/150/28/28/28 N m.
MAX_JOINT_SPEED = math.pi
JOINT_LIMITS = (2 * math.pi, 2 * math.pi, math.pi, 2 * math.pi, 2 * math.pi, 2 * math.pi)
JOINT_EFFORT = (150.0, 150.0, 150.0, 28.0, 28.0, 28.0)
# UR publishes no joint acceleration limit. 10 rad/s^2 is chosen: a 40 deg swing then
# needs about 0.37 s, and larger swings reach the speed limit (a choice, see README).
MAX_JOINT_ACCELERATION = 10.0


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def forward_kinematics(q: np.ndarray, tool_offset: float = 0.0) -> np.ndarray:
    """Base-to-flange (tool0) transform of the UR5e; ``tool_offset`` extends it along z."""
    t = np.eye(4)
    for i in range(6):
        t = t @ dh_transform(float(q[i]), DH_D[i], DH_A[i], DH_ALPHA[i])
    if tool_offset:
        t = t @ dh_transform(0.0, tool_offset, 0.0, 0.0)
    return t


def swing_frames(
    q: np.ndarray, qd: np.ndarray, base_position: tuple = (0.0, 0.0, 0.0), base_yaw: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Flange frames of the UR5e along a swing of joints 2-4, in closed form.

    Joints 2, 3 and 4 turn about parallel axes, so with joints 1, 5 and 6 fixed the flange
    moves as a planar linkage between two constant transforms: the same frames as
    :func:`forward_kinematics` row by row, at a fraction of the cost.

    :param q: joint angles, shape (N, 6); columns 0, 4, 5 must be the same in every row
    :param qd: joint velocities, shape (N, 6); columns 0, 4, 5 must be zero
    :param base_position: where the arm base stands in the frame of the results
    :param base_yaw: the base's yaw in that frame
    :return: positions (N, 3), rotations (N, 3, 3), linear and angular velocities (N, 3)
        and unit quaternions (x, y, z, w) of the rotations (N, 4)
    """
    q, qd = np.atleast_2d(q), np.atleast_2d(qd)
    fixed = q[:, [0, 4, 5]]
    if np.any(fixed != fixed[0]) or np.any(qd[:, [0, 4, 5]] != 0.0):
        raise ValueError("swing_frames needs joints 1, 5 and 6 fixed")
    r_head, p_head, p_tail, big_c, big_s, big_k, q_cos, q_sin = _swing_constants(
        *fixed[0], tuple(base_position), base_yaw
    )
    q2, q3, theta = q[:, 1], q[:, 1] + q[:, 2], q[:, 1] + q[:, 2] + q[:, 3]
    w2, w3, wt = qd[:, 1], qd[:, 1] + qd[:, 2], qd[:, 1] + qd[:, 2] + qd[:, 3]
    c2, s2, c3, s3 = np.cos(q2), np.sin(q2), np.cos(q3), np.sin(q3)
    ct, st = np.cos(theta), np.sin(theta)
    a2, a3 = DH_A[1], DH_A[2]
    zero = np.zeros(len(q))
    # After joint 1: the linkage's end plus the tail's offset turned by theta about z.
    off = np.stack([ct * p_tail[0] - st * p_tail[1], st * p_tail[0] + ct * p_tail[1], zero], 1)
    local = np.stack([a2 * c2 + a3 * c3, a2 * s2 + a3 * s3, zero + DH_D[3]], 1) + off
    local_v = np.stack(
        [
            -a2 * s2 * w2 - a3 * s3 * w3 - wt * off[:, 1],
            a2 * c2 * w2 + a3 * c3 * w3 + wt * off[:, 0],
            zero,
        ],
        1,
    )
    local[:, 2] += p_tail[2]
    rot = ct[:, None, None] * big_c + st[:, None, None] * big_s + big_k
    quat = np.cos(theta / 2)[:, None] * q_cos + np.sin(theta / 2)[:, None] * q_sin
    pos = p_head + local @ r_head.T
    lin = local_v @ r_head.T
    ang = wt[:, None] * r_head[:, 2]
    return pos, rot, lin, ang, quat


def joint_origins(
    q: np.ndarray, base_position: tuple = (0.0, 0.0, 0.0), base_yaw: float = 0.0
) -> np.ndarray:
    """Origins of the DH frames 1 to 6 (shoulder to flange) for every row of ``q``, in the
    frame where the base stands at ``base_position`` with yaw ``base_yaw``; shape (N, 6, 3)."""
    q = np.atleast_2d(q)
    n = len(q)
    t = np.broadcast_to(dh_transform(base_yaw, 0.0, 0.0, 0.0), (n, 4, 4)).copy()
    t[:, :3, 3] = base_position
    out = np.empty((n, 6, 3))
    link = np.zeros((n, 4, 4))
    link[:, 3, 3] = 1.0
    for i in range(6):
        ct, st = np.cos(q[:, i]), np.sin(q[:, i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        link[:, 0, 0], link[:, 0, 1], link[:, 0, 2], link[:, 0, 3] = (
            ct,
            -st * ca,
            st * sa,
            DH_A[i] * ct,
        )
        link[:, 1, 0], link[:, 1, 1], link[:, 1, 2], link[:, 1, 3] = (
            st,
            ct * ca,
            -ct * sa,
            DH_A[i] * st,
        )
        link[:, 2, 1], link[:, 2, 2], link[:, 2, 3] = sa, ca, DH_D[i]
        t = t @ link
        out[:, i] = t[:, :3, 3]
    return out


@functools.lru_cache(maxsize=256)
def _swing_constants(
    q1: float, q5: float, q6: float, base_position: tuple, base_yaw: float
) -> tuple[np.ndarray, ...]:
    """The parts of :func:`swing_frames` fixed by joints 1, 5 and 6 (one set per slot)."""
    base = dh_transform(base_yaw, 0.0, 0.0, 0.0)
    base[:3, 3] = base_position
    head = base @ dh_transform(q1, DH_D[0], DH_A[0], DH_ALPHA[0])
    # Joint 4's frame ends with Tz(d4) Rx(alpha4); what follows it is constant too.
    tail = dh_transform(0.0, 0.0, 0.0, DH_ALPHA[3]) @ (
        dh_transform(q5, DH_D[4], DH_A[4], DH_ALPHA[4])
        @ dh_transform(q6, DH_D[5], DH_A[5], DH_ALPHA[5])
    )
    r_head, p_head = head[:3, :3], head[:3, 3]
    r_tail, p_tail = tail[:3, :3], tail[:3, 3]
    # r_head Rz(theta) r_tail = cos(theta) C + sin(theta) S + K for constant C, S, K.
    h0, h1, h2 = r_head[:, 0], r_head[:, 1], r_head[:, 2]
    big_c = np.outer(h0, r_tail[0]) + np.outer(h1, r_tail[1])
    big_s = np.outer(h1, r_tail[0]) - np.outer(h0, r_tail[1])
    big_k = np.outer(h2, r_tail[2])
    # Likewise the quaternion: q_head (cos(theta/2) + sin(theta/2) k) q_tail.
    qh, qt = rotation_quaternions(r_head[None])[0], rotation_quaternions(r_tail[None])[0]
    q_cos = quaternion_product(qh, qt)
    q_sin = quaternion_product(quaternion_product(qh, np.array([0.0, 0.0, 1.0, 0.0])), qt)
    return r_head, p_head, p_tail, big_c, big_s, big_k, q_cos, q_sin


def quaternion_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def rotation_quaternions(rot: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices, shape (N, 3, 3) -> (N, 4)."""
    m = rot
    d0, d1, d2 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # Four candidate forms; each row uses the best-conditioned one (largest pivot).
    pivots = np.stack([1 + d0 + d1 + d2, 1 + d0 - d1 - d2, 1 - d0 + d1 - d2, 1 - d0 - d1 + d2], -1)
    a, b = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0]
    c, xy = m[:, 1, 0] - m[:, 0, 1], m[:, 0, 1] + m[:, 1, 0]
    xz, yz = m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    cand = np.stack(
        [
            np.stack([a, b, c, pivots[:, 0]], -1),
            np.stack([pivots[:, 1], xy, xz, a], -1),
            np.stack([xy, pivots[:, 2], yz, b], -1),
            np.stack([xz, yz, pivots[:, 3], c], -1),
        ],
        axis=1,
    )
    q = cand[np.arange(len(m)), np.argmax(pivots, axis=1)]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


@dataclass(frozen=True)
class SwingProfile:
    """Time law of a straight joint-space swing that passes its end point at speed.

    All joints follow ``q(u) = q_start + u (q_release - q_start)``. The path parameter
    accelerates from rest, cruises at the speed limit if it reaches it, passes ``u = 1``
    (the release angles) at full speed and then brakes to rest past them: a toss must
    still be moving when the gripper opens.

    :param q_start: start joint angles (rad)
    :param q_release: release joint angles (rad)
    :param max_speed: joint speed limit (rad/s)
    :param max_acceleration: joint acceleration limit (rad/s^2)
    """

    q_start: np.ndarray
    q_release: np.ndarray
    max_speed: float = MAX_JOINT_SPEED
    max_acceleration: float = MAX_JOINT_ACCELERATION

    @cached_property
    def _span(self) -> float:
        return max(float(np.max(np.abs(self.q_release - self.q_start))), 1e-6)

    @cached_property
    def path_speed(self) -> float:
        """Path speed du/dt at release."""
        v, a = self.max_speed / self._span, self.max_acceleration / self._span
        return min(v, math.sqrt(2.0 * a))

    @cached_property
    def path_acceleration(self) -> float:
        return self.max_acceleration / self._span

    @cached_property
    def release_time(self) -> float:
        """Time from rest at the start angles to passing the release angles."""
        a, v = self.path_acceleration, self.path_speed
        t_acc = v / a
        d_acc = 0.5 * a * t_acc**2
        return t_acc + max(0.0, 1.0 - d_acc) / v

    @cached_property
    def stop_time(self) -> float:
        """Time at which the arm is at rest again after release."""
        return self.release_time + self.path_speed / self.path_acceleration

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Joint positions and velocities at time ``t`` after the swing starts."""
        a, v = self.path_acceleration, self.path_speed
        t_acc, t_rel = v / a, self.release_time
        # Time laws are sampled at every physics step: keep this free of numpy reductions.
        if t <= t_acc:
            u, du = 0.5 * a * t * t, a * t
        elif t <= t_rel:
            u, du = 0.5 * a * t_acc**2 + v * (t - t_acc), v
        else:
            tb = min(t - t_rel, v / a)
            u, du = 1.0 + v * tb - 0.5 * a * tb * tb, v - a * tb
        return self.q_start + u * self._delta, du * self._delta

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`sample` at many times at once: positions and velocities, shape (N, 6)."""
        a, v = self.path_acceleration, self.path_speed
        t_acc, t_rel = v / a, self.release_time
        t = np.asarray(times, dtype=float)
        tb = np.clip(t - t_rel, 0.0, v / a)
        u = np.where(
            t <= t_acc,
            0.5 * a * t * t,
            np.where(
                t <= t_rel, 0.5 * a * t_acc**2 + v * (t - t_acc), 1.0 + v * tb - 0.5 * a * tb * tb
            ),
        )
        du = np.where(t <= t_acc, a * t, np.where(t <= t_rel, v, v - a * tb))
        return self.q_start + u[:, None] * self._delta, du[:, None] * self._delta

    @cached_property
    def _delta(self) -> np.ndarray:
        return self.q_release - self.q_start


def move_time(
    q_from: np.ndarray,
    q_to: np.ndarray,
    max_speed: float = MAX_JOINT_SPEED,
    max_acceleration: float = MAX_JOINT_ACCELERATION,
) -> float:
    """Duration of a synchronised rest-to-rest trapezoidal joint move (s)."""
    span = float(np.max(np.abs(np.asarray(q_to) - np.asarray(q_from))))
    if span <= 0.0:
        return 0.0
    if span <= max_speed**2 / max_acceleration:
        return 2.0 * math.sqrt(span / max_acceleration)
    return span / max_speed + max_speed / max_acceleration


# Robotiq 2F-140 product sheet: stroke 0-140 mm, grip force 10-125 N, closing speed up to
# 250 mm/s, about 1 kg. The grasp point (pad centre) sits GRASP_DEPTH along tool0's z.
GRIPPER_STROKE = 0.140
GRIP_FORCE_MAX = 125.0
GRIPPER_SPEED = 0.25
GRIPPER_BODY = 0.13
FINGER_LENGTH = 0.10
GRASP_DEPTH = GRIPPER_BODY + 0.07
