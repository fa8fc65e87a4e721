"""UR5e kinematics and joint trajectories (numpy only, no physics)."""

from __future__ import annotations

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
