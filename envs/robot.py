"""The UR5e + 2F-140 in the physics world: configurations, motor-driven motions, grasp."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .kinematics import (
    GRASP_DEPTH,
    GRIP_FORCE_MAX,
    GRIPPER_SPEED,
    GRIPPER_STROKE,
    JOINT_EFFORT,
    MAX_JOINT_ACCELERATION,
    MAX_JOINT_SPEED,
    SwingProfile,
    move_time,
)
from .sim import Sim

ARM_JOINTS = (0, 1, 2, 3, 4, 5)
FINGER_JOINTS = (8, 9)
GRASP_LINK = 10
GRIPPER_LINK = 7
GRIPPER_COM_Z = 0.06  # inertial origin of gripper_base in the URDF
# The shoulder-to-wrist lateral offset (DH d4): the swing plane of joints 2-4 passes this
# far beside the base axis.
SWING_PLANE_OFFSET = 0.1333
# Pad friction on cardboard; the grip can hold at most 2 * mu * F (two pads).
PAD_FRICTION = 0.6
# A position-controlled gripper squeezes harder the further its commanded width is below the
# box: 15 N per mm, saturating at the 2F-140's 125 N.
GRIP_STIFFNESS = 15000.0


def grip_force(opening_width: float, box_thickness: float) -> float:
    """Grip force (N) when the gripper is commanded to ``opening_width`` on a box."""
    squeeze = box_thickness - opening_width
    return float(np.clip(GRIP_STIFFNESS * squeeze, 0.0, GRIP_FORCE_MAX))


@dataclass(frozen=True)
class GraspState:
    """How the box is held: the paper's 4-value state.

    :param horizontal: grasp point offset from the box centre along its width (m)
    :param vertical: depth of the grasp point below the box top (m)
    :param angle: gripper angle at grasping, about the finger axis (rad)
    :param width: gripper opening width commanded at grasping (m)
    """

    horizontal: float
    vertical: float
    angle: float
    width: float


class Arm:
    """The arm and gripper of one :class:`~sb3_toss.envs.sim.Sim`.

    :param sim: the physics client wrapper
    :param base_position: world position of the arm base
    :param yaw: base yaw; pi makes joint 1 = 0 point the arm along world +x
    """

    def __init__(self, sim: Sim, base_position: tuple[float, float, float], yaw: float = math.pi):
        self.sim = sim
        self.base = np.asarray(base_position, dtype=float)
        self.yaw = yaw
        self.body = sim.load_asset("ur5e_2f140.urdf", base_position, yaw)
        sim.set_joint_damping(self.body, ARM_JOINTS, 0.0)
        for link in FINGER_JOINTS:
            sim.set_friction(self.body, link, PAD_FRICTION)
        self.grasp_constraint: int | None = None
        self.held: int | None = None

    # -- configurations -----------------------------------------------------------
    def aim(self, target_xy: np.ndarray) -> float:
        """Joint 1 angle that puts the swing plane of joints 2-4 through ``target_xy``."""
        rel = np.asarray(target_xy, dtype=float) - self.base[:2]
        r = float(np.hypot(*rel))
        phi = math.atan2(rel[1], rel[0]) + (math.pi - self.yaw)
        return phi - math.asin(min(1.0, SWING_PLANE_OFFSET / max(r, SWING_PLANE_OFFSET)))

    def toss_direction(self, q1: float) -> np.ndarray:
        """Horizontal unit vector of the swing plane for joint 1 angle ``q1``."""
        a = q1 + self.yaw - math.pi
        return np.array([math.cos(a), math.sin(a)])

    @staticmethod
    def wrist(q1: float) -> tuple[float, float]:
        """Joints 5, 6 that keep the tool pointing down in the swing plane and the fingers
        closing along world y, so the box stays square to the container whatever q1 is."""
        return -math.pi / 2, math.pi / 2 + q1

    def configuration(self, q1: float, q234: np.ndarray) -> np.ndarray:
        q5, q6 = self.wrist(q1)
        return np.array([q1, q234[0], q234[1], q234[2], q5, q6])

    def reset(self, q: np.ndarray, finger_half: float = GRIPPER_STROKE / 2) -> None:
        """Teleport the arm to ``q`` at rest and hold it there with the motors."""
        self.sim.reset_joints(self.body, ARM_JOINTS, q)
        self.sim.reset_joints(self.body, FINGER_JOINTS, (finger_half, finger_half))
        self.hold(q, finger_half)

    def hold(self, q: np.ndarray, finger_half: float) -> None:
        self.drive(q, np.zeros(6))
        self.drive_fingers(finger_half)

    def drive(self, q: np.ndarray, qd: np.ndarray) -> None:
        """One trajectory sample to the joint motors (torque-limited as the UR5e)."""
        self.sim.drive_joints(self.body, ARM_JOINTS, q, qd, JOINT_EFFORT)

    def drive_fingers(self, half_width: float) -> None:
        hw = float(np.clip(half_width, 0.0, GRIPPER_STROKE / 2))
        self.sim.drive_joints(
            self.body,
            FINGER_JOINTS,
            (hw, hw),
            (0.0, 0.0),
            (GRIP_FORCE_MAX,) * 2,
            position_gain=0.2,
        )

    def joint_positions(self) -> np.ndarray:
        return self.sim.joint_positions(self.body, ARM_JOINTS)

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.sim.link_pose(self.body, GRASP_LINK)

    # -- grasp ----------------------------------------------------------------------
    def prepare_grasp(self, box: int) -> None:
        """Create the (inactive) grasp constraint on ``box``; do it before saving the world
        state, since a restored state must contain the same constraints."""
        # On the heavy gripper housing, not the massless grasp-point link: a constraint on a
        # near-zero-mass link makes the multibody solver unstable.
        self.grasp_constraint = self.sim.create_fixed_constraint(
            self.body, GRIPPER_LINK, box, (0.0, 0.0, GRASP_DEPTH - GRIPPER_COM_Z)
        )

    def attach(self, box: int, box_in_grasp: tuple[np.ndarray, np.ndarray], force: float) -> None:
        """Hold ``box`` at ``box_in_grasp`` (pose in the grasp frame) with a grip that can
        pull at most ``force`` newtons: a friction limit, never an unbreakable weld."""
        if self.grasp_constraint is None:
            raise RuntimeError("prepare_grasp() must run before the world state is saved")
        pos, orn = self.sim.invert(*box_in_grasp)
        gp, go = self.grasp_pose()
        self.sim.set_pose(box, *self.sim.multiply(gp, go, *box_in_grasp))
        self.sim.set_constraint(self.grasp_constraint, force, pos, orn)
        for link in FINGER_JOINTS:
            # The constraint stands in for the pads' friction while held.
            self.sim.set_collision(self.body, link, box, -1, False)
        self.held = box

    def release(self) -> None:
        """Open the gripper: the constraint lets go and the fingers move apart."""
        if self.grasp_constraint is not None:
            self.sim.set_constraint(self.grasp_constraint, 0.0)
        if self.held is not None:
            for link in FINGER_JOINTS:
                self.sim.set_collision(self.body, link, self.held, -1, True)
        self.drive_fingers(GRIPPER_STROKE / 2)
        self.held = None


def swing(q_start: np.ndarray, q_release: np.ndarray) -> SwingProfile:
    """The toss swing under the UR5e limits."""
    return SwingProfile(q_start, q_release, MAX_JOINT_SPEED, MAX_JOINT_ACCELERATION)


def transfer_time(q_from: np.ndarray, q_to: np.ndarray) -> float:
    """Rest-to-rest joint move time under the UR5e limits."""
    return move_time(q_from, q_to, MAX_JOINT_SPEED, MAX_JOINT_ACCELERATION)


def gripper_time(distance: float) -> float:
    """Time for the fingers to close or open by ``distance`` (total, both fingers)."""
    return abs(distance) / GRIPPER_SPEED
