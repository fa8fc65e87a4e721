"""The UR5e + 2F-140 in the physics world: configurations, motor-driven motions, grasp."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from .kinematics import (
    FINGER_LENGTH,
    GRASP_DEPTH,
    GRIP_FORCE_MAX,
    GRIPPER_BODY,
    GRIPPER_SPEED,
    GRIPPER_STROKE,
    JOINT_EFFORT,
    MAX_JOINT_ACCELERATION,
    MAX_JOINT_SPEED,
    SwingProfile,
    move_time,
    swing_frames,
)
from .sim import Sim

ARM_JOINTS = (0, 1, 2, 3, 4, 5)
FINGER_JOINTS = (8, 9)
GRASP_LINK = 10
GRIPPER_LINK = 7
GRIPPER_COM_Z = 0.06  # inertial origin of gripper_base in the URDF
# The hand alone (see Hand), shaped as the URDF's gripper: housing and finger boxes, their
# centres along the flange z axis.
PALM_HALF = (0.035, 0.08, GRIPPER_BODY / 2)
PALM_CENTER_Z = GRIPPER_BODY / 2
FINGER_HALF = (0.0135, 0.008, FINGER_LENGTH / 2)
FINGER_CENTER_Z = GRIPPER_BODY + FINGER_LENGTH / 2
BASE_RADIUS, BASE_HEIGHT = 0.075, 0.09
HAND_COLOR = (0.1, 0.1, 0.1, 1.0)
# The mass of each driven part. Reset to the kinematic pose every step, a part is moved by
# the box only within a step, as much as this mass lets it: the give of a motor-driven
# arm. Release velocities agree best with the full arm's at about 2 kg (the README's
# fidelity benchmark, --hand-mass).
HAND_MASS = 2.0
HAND_PARK = (3.0, -3.0, 0.5)
# The hand's extent in the flange frame (housing, and fingers at full stroke) and the gap
# beyond it at which a released box can no longer meet it: more than the box and the
# hand move apart in the two steps between looks. Measured on the full arm, a box that has
# left the gripper does not come back to it (see Hand).
HAND_EXTENT = (0.035, GRIPPER_STROKE / 2 + 0.016, GRIPPER_BODY + FINGER_LENGTH)
CLEAR_GAP = 0.03
# Measured on the full arm: the motors end each step one step ahead of the set-point's
# position; the finger motors close a fifth of the gap to their target per step and are
# still within 0.01 mm after 40 steps.
TRACKING_LEAD_STEPS = 1.0
FINGER_GAIN = 0.2
FINGER_SETTLE_STEPS = 40
# The shoulder-to-wrist lateral offset (DH d4): the swing plane of joints 2-4 passes this
# far beside the base axis.
SWING_PLANE_OFFSET = 0.1333
# Pad friction on cardboard; the grip can hold at most 2 * mu * F (two pads).
PAD_FRICTION = 0.6
# A position-controlled gripper squeezes harder the further its commanded width is below the
# box: 15 N per mm, saturating at the 2F-140's 125 N.
GRIP_STIFFNESS = 15000.0


#: a driven body's commands, see :meth:`~sb3_toss.envs.sim.Sim.step_driven`
Drive = tuple[int, int, list[float]]
#: ``advance(i, n, box_position=None, on_step=None)``: see :meth:`Robot.follow`
Advance = Callable[[int, int, Sequence[float] | None, Callable[[int], None] | None], None]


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


def plane_distance(target_xy: np.ndarray, base_xy: np.ndarray) -> float:
    """How far ``target_xy`` lies along the swing plane aimed at it, from the plane's point
    nearest the base axis (the plane passes :data:`SWING_PLANE_OFFSET` beside that axis)."""
    r = float(np.hypot(*(np.asarray(target_xy, dtype=float) - np.asarray(base_xy, dtype=float))))
    return math.sqrt(max(r * r - SWING_PLANE_OFFSET**2, 0.0))


class Robot:
    """What the full arm and the hand alone share: the arm's geometry (aiming, the swing
    plane, tool-down configurations) and the friction-limited grasp.

    :param sim: the physics client wrapper
    :param base_position: world position of the arm base
    :param yaw: base yaw; pi makes joint 1 = 0 point the arm along world +x
    """

    #: the two finger links of :attr:`body`
    finger_links: tuple[int, ...] = ()

    def __init__(self, sim: Sim, base_position: tuple[float, float, float], yaw: float):
        self.sim = sim
        self.base = np.asarray(base_position, dtype=float)
        self.yaw = yaw
        self.body = -1
        #: every body of the robot (a box touching one has touched the robot, nothing else)
        self.bodies: frozenset[int] = frozenset()
        self.grasp_constraint: int | None = None
        self.held: int | None = None

    def is_finger(self, body: int, link: int) -> bool:
        """Whether (``body``, ``link``) is one of the two fingers."""
        return body == self.body and link in self.finger_links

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

    # -- motion -----------------------------------------------------------------------
    def reset(self, q: np.ndarray, finger_half: float = GRIPPER_STROKE / 2) -> None:
        """Put the gripper where the arm has it at ``q``, at rest, and hold it there."""
        raise NotImplementedError

    def follow(self, profile: SwingProfile, times: np.ndarray) -> Advance:
        """Plan a swing; the returned ``advance(i, n, box_position=None, on_step=None)``
        runs physics steps ``i`` to ``i + n - 1``, the gripper following ``profile`` to
        ``times[i]`` during step ``i`` (past the end it holds the last pose), and calls
        ``on_step(i + 1)`` after each step. ``box_position`` is the released box's
        position, for a stand-in that need not follow once the box is away."""
        raise NotImplementedError

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World pose of the grasp point (the pads' centre)."""
        raise NotImplementedError

    # -- grasp ----------------------------------------------------------------------
    def prepare_grasp(self, box: int) -> None:
        """Create the (inactive) grasp constraint on ``box``; do it before saving the world
        state, since a restored state must contain the same constraints."""
        raise NotImplementedError

    def attach(self, box: int, box_in_grasp: tuple[np.ndarray, np.ndarray], force: float) -> None:
        """Hold ``box`` at ``box_in_grasp`` (pose in the grasp frame) with a grip that can
        pull at most ``force`` newtons: a friction limit, never an unbreakable weld."""
        if self.grasp_constraint is None:
            raise RuntimeError("prepare_grasp() must run before the world state is saved")
        pos, orn = self.sim.invert(*box_in_grasp)
        gp, go = self.grasp_pose()
        self.sim.set_pose(box, *self.sim.multiply(gp, go, *box_in_grasp))
        self.sim.set_constraint(self.grasp_constraint, force, pos, orn)
        self.held = box

    def release(self) -> None:
        """Open the gripper: the constraint lets go (subclasses move the fingers apart)."""
        if self.grasp_constraint is not None:
            self.sim.set_constraint(self.grasp_constraint, 0.0)
        self.held = None


class Arm(Robot):
    """The full arm and gripper of one :class:`~sb3_toss.envs.sim.Sim`: joint motors track
    every motion, the arm's links are in the solver. Placements always use it.

    :param sim: the physics client wrapper
    :param base_position: world position of the arm base
    :param yaw: base yaw; pi makes joint 1 = 0 point the arm along world +x
    """

    finger_links = FINGER_JOINTS

    def __init__(self, sim: Sim, base_position: tuple[float, float, float], yaw: float = math.pi):
        super().__init__(sim, base_position, yaw)
        self.body = sim.load_asset("ur5e_2f140.urdf", base_position, yaw)
        self.bodies = frozenset({self.body})
        sim.set_joint_damping(self.body, ARM_JOINTS, 0.0)
        for link in FINGER_JOINTS:
            sim.set_friction(self.body, link, PAD_FRICTION)

    def reset(self, q: np.ndarray, finger_half: float = GRIPPER_STROKE / 2) -> None:
        """Teleport the arm to ``q`` at rest and hold it there with the motors."""
        self.sim.reset_joints(self.body, ARM_JOINTS, q)
        self.sim.reset_joints(self.body, FINGER_JOINTS, (finger_half, finger_half))
        self.hold(q, finger_half)

    def hold(self, q: np.ndarray, finger_half: float) -> None:
        self.drive(q, np.zeros(6))
        self.drive_fingers(finger_half)

    def drive_fingers(self, half_width: float) -> None:
        hw = float(np.clip(half_width, 0.0, GRIPPER_STROKE / 2))
        self.sim.drive_joints(
            self.body,
            self.finger_links,
            (hw, hw),
            (0.0, 0.0),
            (GRIP_FORCE_MAX,) * 2,
            position_gain=0.2,
        )

    def attach(self, box: int, box_in_grasp: tuple[np.ndarray, np.ndarray], force: float) -> None:
        super().attach(box, box_in_grasp, force)
        for link in self.finger_links:
            # While held, the constraint stands in for the pads' friction.
            self.sim.set_collision(self.body, link, box, -1, False)

    def release(self) -> None:
        if self.held is not None:
            for link in self.finger_links:
                self.sim.set_collision(self.body, link, self.held, -1, True)
        super().release()
        self.drive_fingers(GRIPPER_STROKE / 2)

    def drive(self, q: np.ndarray, qd: np.ndarray) -> None:
        """One trajectory sample to the joint motors (torque-limited as the UR5e)."""
        self.sim.drive_joints(self.body, ARM_JOINTS, q, qd, JOINT_EFFORT)

    def follow(self, profile: SwingProfile, times: np.ndarray) -> Advance:
        n_plan, sim = len(times), self.sim

        def advance(i: int, n: int, box_position=None, on_step=None) -> None:
            for j in range(i, i + n):
                if j < n_plan:  # past the end the motors hold their last set-point
                    self.drive(*profile.sample(float(times[j])))
                sim.step()
                if on_step is not None:
                    on_step(j + 1)

        return advance

    def joint_positions(self) -> np.ndarray:
        return self.sim.joint_positions(self.body, ARM_JOINTS)

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        return self.sim.link_pose(self.body, GRASP_LINK)

    def prepare_grasp(self, box: int) -> None:
        # On the heavy gripper housing, not the massless grasp-point link: a constraint on a
        # near-zero-mass link makes the multibody solver unstable.
        self.grasp_constraint = self.sim.create_fixed_constraint(
            self.body, GRIPPER_LINK, box, (0.0, 0.0, GRASP_DEPTH - GRIPPER_COM_Z)
        )


class Hand(Robot):
    """The gripper alone, moved along the arm's forward kinematics: the fast toss's
    stand-in for the arm.

    From the start angles on, only the gripper, the box and what the box touches decide a
    toss, and the arm's joints follow their time laws closely, so the housing and the two
    fingers are bodies given, step by step, the poses and velocities that the arm's
    kinematics give them, and the arm's links stay out of the solver. What the full arm
    shows (1,000 random tosses, see the README) decides what is kept: its links other than the
    gripper's touch nothing but their pedestal, the fingers touch nothing while the box is
    held, and a box touches only the housing, the fingers and the arm's base (kept here
    as a static cylinder). So the fingers join at release, opening as the full arm's
    finger motors open them, and once the box (a sphere around its corners) is
    :data:`CLEAR_GAP` beyond the hand's extent, the hand leaves the scene. The parts' mass
    (:data:`HAND_MASS`) gives the box the arm's give within a step; they are static
    whenever they are not moving. The grasp constraint, the shapes and the frictions are
    those of the full arm.

    :param sim: the physics client wrapper
    :param base_position: world position of the (absent) arm base
    :param box_radius: half the diagonal of the boxes it tosses (m)
    :param yaw: base yaw, as for :class:`Arm`
    """

    def __init__(
        self,
        sim: Sim,
        base_position: tuple[float, float, float],
        box_radius: float,
        yaw: float = math.pi,
    ):
        super().__init__(sim, base_position, yaw)
        self.box_radius = float(box_radius)
        #: mass of each driven part (kg), taken when the part starts moving
        self.part_mass = HAND_MASS
        # The housing is a multibody (a base without joints): the grasp constraint from it
        # to the multibody box is then as stable as the full arm's.
        part = {"mass": HAND_MASS, "rgba": HAND_COLOR, "restitution": 0.0, "spinning": 0.0}
        self.palm = sim.create_box(PALM_HALF, HAND_PARK, friction=0.5, maximal=False, **part)
        self.fingers = tuple(
            sim.create_box(FINGER_HALF, HAND_PARK, friction=PAD_FRICTION, **part) for _ in range(2)
        )
        x, y, z = base_position
        shoulder = sim.create_cylinder(BASE_RADIUS, BASE_HEIGHT, (x, y, z + BASE_HEIGHT / 2))
        self.body = self.palm
        self.bodies = frozenset({self.palm, *self.fingers, shoulder})
        for finger in self.fingers:
            sim.set_collision(self.palm, -1, finger, -1, False)
        sim.set_collision(self.fingers[0], -1, self.fingers[1], -1, False)
        self._gravity = float(-sim.gravity * sim.timestep)
        self._moving: set[int] = {self.palm, *self.fingers}
        self._finger_half = GRIPPER_STROKE / 2
        self._q_rest = np.zeros(6)
        self._plan: dict[str, np.ndarray] = {}
        self._drives: list[Drive] = []
        self._next = 0
        self._active = False
        self._freeze(self._moving)

    def is_finger(self, body: int, link: int) -> bool:
        return body in self.fingers

    # -- the parts in the solver ------------------------------------------------------
    def _freeze(self, parts: set[int]) -> None:
        """Make ``parts`` static (no solver cost while they are not moving)."""
        for b in parts & self._moving:
            self.sim.set_mass(b, 0.0)
        self._moving -= parts

    def _thaw(self, parts: set[int]) -> None:
        m = self.part_mass
        for b in parts - self._moving:
            if b == self.palm:  # a multibody base needs its inertia given with the mass
                hx, hy, hz = PALM_HALF
                inertia = (
                    m / 3 * (hy**2 + hz**2),
                    m / 3 * (hx**2 + hz**2),
                    m / 3 * (hx**2 + hy**2),
                )
                self.sim.set_inertia(b, -1, m, inertia)
            else:
                self.sim.set_mass(b, m)
        self._moving |= parts

    def _leave(self) -> None:
        """Take the hand out of the scene for the rest of the toss."""
        self._freeze(self._moving)
        for b in (self.palm, *self.fingers):
            self.sim.set_pose(b, HAND_PARK)
        self._active = False

    # -- kinematics -----------------------------------------------------------------------
    def _kinematics(self, q: np.ndarray, qd: np.ndarray) -> dict[str, np.ndarray]:
        """World frames of the flange for the arm ending step i at ``q[i + 1]`` moving at
        ``qd[i + 1]``; row 0 is where it starts step 0."""
        pos, rot, lin, ang, quat = swing_frames(q, qd, tuple(self.base), self.yaw)
        return {
            "pos": pos[1:],
            "lin": lin[1:],
            "ang": ang[1:],
            "y": rot[1:, :, 1],
            "z": rot[1:, :, 2],
            # A step starts in the orientation the previous one ended in.
            "quat": quat[:-1],
        }

    def _drive(
        self,
        body: int,
        first: int,
        k: dict[str, np.ndarray],
        y: np.ndarray | float,
        z: float,
        rate: np.ndarray | None = None,
    ) -> Drive:
        """Commands for ``body`` from step ``first`` on: a part centred ``y`` and ``z``
        along the flange's y and z axes, ``y`` changing at ``rate``."""
        lever = np.asarray(y).reshape(-1, 1) * k["y"] + z * k["z"]
        w = k["ang"]
        lin = k["lin"] + np.stack(
            [
                w[:, 1] * lever[:, 2] - w[:, 2] * lever[:, 1],
                w[:, 2] * lever[:, 0] - w[:, 0] * lever[:, 2],
                w[:, 0] * lever[:, 1] - w[:, 1] * lever[:, 0],
            ],
            axis=1,
        )
        if rate is not None:
            lin += rate[:, None] * k["y"]
        # The step integrates the position with the set velocity, so it starts one step
        # back; gravity is pre-paid in the velocity, as the arm's motors hold the hand up.
        start = k["pos"] + lever - lin * self.sim.timestep
        lin[:, 2] += self._gravity
        return body, first, np.hstack([start, k["quat"], lin, w]).ravel().tolist()

    # -- motion -----------------------------------------------------------------------------
    def reset(self, q: np.ndarray, finger_half: float = GRIPPER_STROKE / 2) -> None:
        """Put the housing where the arm has it at ``q``, at rest; the fingers join at
        release (see the class notes)."""
        q = np.asarray(q, dtype=float)
        self._freeze(set(self.fingers))
        self._thaw({self.palm})
        self._finger_half = finger_half
        self._q_rest = q
        rest = self._kinematics(np.vstack([q, q]), np.zeros((2, 6)))
        _, _, row = self._drive(self.palm, 0, rest, 0.0, PALM_CENTER_Z)
        self.sim.set_pose(self.palm, row[0:3], row[3:7])
        self.sim.set_velocity(self.palm, row[7:10], row[10:13])

    def follow(self, profile: SwingProfile, times: np.ndarray) -> Advance:
        """Plan the housing (and, after :meth:`release`, the fingers); see
        :meth:`Robot.follow`. Once the released box is clear of the hand (see the class
        notes), the hand leaves; once the plan is over, it stays where it stopped."""
        # After the arm stops, the fingers may still be opening: hold the pose that long.
        t = np.concatenate([[0.0], times, np.full(FINGER_SETTLE_STEPS, times[-1])])
        q, qd = profile.sample_many(t)
        qd[len(times) + 1 :] = 0.0
        # The arm's motors reach a set-point's velocity within the step and end it one step
        # ahead of its position (measured on the full arm); the hand moves the same way.
        q[1:] += TRACKING_LEAD_STEPS * self.sim.timestep * qd[1:]
        q[0] = self._q_rest
        k = self._plan = self._kinematics(q, qd)
        n_plan = len(t) - 1
        self._drives = [self._drive(self.palm, 0, k, 0.0, PALM_CENTER_Z)]
        x_axis = np.cross(k["y"], k["z"])
        frames = np.hstack([k["pos"], x_axis, k["y"], k["z"]]).tolist()
        hx, hy, hz = HAND_EXTENT
        clear = self.box_radius + CLEAR_GAP
        self._active = True
        sim = self.sim

        def advance(i: int, n: int, box_position=None, on_step=None) -> None:
            if self._active and box_position is not None and i < n_plan:
                # The box's centre in the flange frame, against the hand's extent there.
                px, py, pz, xx, xy, xz, yx, yy, yz, zx, zy, zz = frames[i]
                dx, dy, dz = box_position[0] - px, box_position[1] - py, box_position[2] - pz
                lz = dx * zx + dy * zy + dz * zz
                gap_x = abs(dx * xx + dy * xy + dz * xz) - hx
                gap_y = abs(dx * yx + dy * yy + dz * yz) - hy
                gap_z = max(lz - hz, -lz)
                gap = math.hypot(max(gap_x, 0.0), max(gap_y, 0.0), max(gap_z, 0.0))
                if gap > clear:
                    self._leave()
            if on_step is None and self._active and i + n <= n_plan:
                sim.step_driven(self._drives, i, n)  # the common case, in one call
                self._next = i + n
                return
            for j in range(i, i + n):
                if self._active and j >= n_plan:
                    self._freeze(self._moving)  # at rest where the arm stopped
                    self._active = False
                if self._active:
                    self._next = j + 1
                    sim.step_driven(self._drives, j)
                else:
                    sim.step()
                if on_step is not None:
                    on_step(j + 1)

        return advance

    def release(self) -> None:
        """Let go; the fingers join, opening as the full arm's finger motors open them:
        each step closes :data:`FINGER_GAIN` of the gap to the full stroke."""
        super().release()
        r, k = self._next, self._plan
        n = len(k["pos"])
        if r >= n or not self._active:
            return
        target, x0 = GRIPPER_STROKE / 2, self._finger_half
        half = target + (x0 - target) * (1.0 - FINGER_GAIN) ** np.arange(1, n - r + 1)
        rate = np.diff(half, prepend=x0) / self.sim.timestep
        tail = {key: v[r:] for key, v in k.items()}
        y = half + FINGER_HALF[1]
        left, right = self.fingers
        self._drives += [
            self._drive(left, r, tail, y, FINGER_CENTER_Z, rate),
            self._drive(right, r, tail, -y, FINGER_CENTER_Z, -rate),
        ]
        self._thaw(set(self.fingers))

    def grasp_pose(self) -> tuple[np.ndarray, np.ndarray]:
        pos, orn = self.sim.pose(self.palm)
        return self.sim.multiply(pos, orn, (0.0, 0.0, GRASP_DEPTH - PALM_CENTER_Z), (0, 0, 0, 1))

    def prepare_grasp(self, box: int) -> None:
        self.grasp_constraint = self.sim.create_fixed_constraint(
            self.palm, -1, box, (0.0, 0.0, GRASP_DEPTH - PALM_CENTER_Z)
        )
        # Changing a collision filter between rigid bodies breaks the world's saved state,
        # so the fingers never touch the box in the hand and the world hands a released
        # box's flight to a twin that they do touch.
        for finger in self.fingers:
            self.sim.set_collision(finger, -1, box, -1, False)


def swing(q_start: np.ndarray, q_release: np.ndarray) -> SwingProfile:
    """The toss swing under the UR5e limits."""
    return SwingProfile(q_start, q_release, MAX_JOINT_SPEED, MAX_JOINT_ACCELERATION)


def transfer_time(q_from: np.ndarray, q_to: np.ndarray) -> float:
    """Rest-to-rest joint move time under the UR5e limits."""
    return move_time(q_from, q_to, MAX_JOINT_SPEED, MAX_JOINT_ACCELERATION)


def gripper_time(distance: float) -> float:
    """Time for the fingers to close or open by ``distance`` (total, both fingers)."""
    return abs(distance) / GRIPPER_SPEED
