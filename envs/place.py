"""One pick-and-place (PP) in physics: carry the box above its slot, lower, open, retreat.

The placement is measured like a toss (:func:`~sb3_toss.envs.toss.execute_toss`) and
returns the same :class:`~sb3_toss.outcome.TossOutcome`, with ``mode="PP"``. The approach to
above the slot starts from a teleported configuration, as the toss starts from its start
angles; the lowering, the opening and the retreat are simulated with the joint motors and
the friction-limited grasp, and their durations follow a Cartesian time law checked against
the UR5e joint speed limit.

Careful lowering: the last part of a placement goes between neighbours with
``SLOT_CLEARANCE`` (6 mm) to spare on each side and 16 mm fingers beside the box, so the
box is lowered at :attr:`PlaceSettings.lower_speed` = 0.05 m/s, the speed at which a
collaborative arm typically inserts; the retreat goes up at the pick station's 0.25 m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sb3_toss.errors import UsageError
from sb3_toss.outcome import TossOutcome

from .kinematics import (
    FINGER_LENGTH,
    GRASP_DEPTH,
    GRIPPER_BODY,
    MAX_JOINT_SPEED,
    forward_kinematics,
)
from .robot import PAD_FRICTION, Arm, GraspState, grip_force, gripper_time, transfer_time
from .scene import SHELF_HEIGHT, WALL_HEIGHT, World
from .toss import CARTESIAN_SPEED, Q_PICK, box_in_grasp, measure_landing, pick_time

# Finger tips below the grasp point (pad centre): the fingers run FINGER_LENGTH from the
# gripper body, the grasp point sits GRASP_DEPTH - GRIPPER_BODY into them.
FINGER_TIP_BELOW_GRASP = FINGER_LENGTH - (GRASP_DEPTH - GRIPPER_BODY)


@dataclass(frozen=True)
class PlaceSettings:
    """How a placement moves and when it is over.

    :param approach_clearance: height of the box bottom above the neighbours' tops when the
        lowering starts (m)
    :param release_gap: height of the box bottom above the shelf when the gripper opens and
        nothing stands beside the fingers (m)
    :param finger_clearance: height of the finger tips above a neighbour or wall beside
        them (along y) when the gripper opens (m)
    :param lower_speed: careful Cartesian speed of the lowering (m/s)
    :param retreat_speed: Cartesian speed of the retreat straight up (m/s)
    :param cartesian_acceleration: acceleration of the straight-line moves (m/s^2)
    :param open_by: how far the gripper opens at release beyond the box depth (m, total)
    :param track_time: time given to the motors to catch up after the lowering (s)
    :param settle_speed: linear speed under which the box is at rest (m/s)
    :param settle_spin: angular speed under which the box is at rest (rad/s)
    :param settle_cap: longest extra simulated time for the box to come to rest (s)
    :param contact_every: check contacts every this many steps
    :param waypoint_step: spacing of the inverse-kinematics waypoints of a straight line (m)
    """

    approach_clearance: float = 0.02
    release_gap: float = 0.003
    finger_clearance: float = 0.005
    lower_speed: float = 0.05
    retreat_speed: float = CARTESIAN_SPEED
    cartesian_acceleration: float = 0.5
    open_by: float = 0.016
    track_time: float = 0.1
    settle_speed: float = 0.02
    settle_spin: float = 0.3
    settle_cap: float = 0.5
    contact_every: int = 2
    waypoint_step: float = 0.02

    def __post_init__(self) -> None:
        for name in (
            "lower_speed",
            "retreat_speed",
            "cartesian_acceleration",
            "waypoint_step",
        ):
            if not getattr(self, name) > 0.0:
                raise UsageError(f"{name}={getattr(self, name)} must be positive")
        if self.release_gap < 0.0 or self.approach_clearance < 0.0 or self.open_by < 0.0:
            raise UsageError("release_gap, approach_clearance and open_by must be >= 0")


# --------------------------------------------------------------------------- inverse kinematics


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def grasp_forward(
    q: np.ndarray, base: np.ndarray, yaw: float, tool_offset: float = GRASP_DEPTH
) -> tuple[np.ndarray, np.ndarray]:
    """World position and rotation of the grasp point (pad centre) at joint angles ``q``."""
    t = forward_kinematics(q, tool_offset)
    rz = _rot_z(yaw)
    return rz @ t[:3, 3] + base, rz @ t[:3, :3]


def _pose_error(
    q: np.ndarray, p_goal: np.ndarray, r_goal: np.ndarray, base: np.ndarray, yaw: float
) -> np.ndarray:
    p, r = grasp_forward(q, base, yaw)
    # Orientation error as a rotation vector (small-angle form), world frame.
    e_rot = 0.5 * sum(np.cross(r[:, i], r_goal[:, i]) for i in range(3))
    return np.concatenate([p_goal - p, e_rot])


def solve_ik(
    q_seed: np.ndarray,
    p_goal: np.ndarray,
    r_goal: np.ndarray,
    base: np.ndarray,
    yaw: float,
    damping: float = 0.02,
    tol: float = 1e-6,
    max_iter: int = 200,
) -> np.ndarray:
    """Damped least squares inverse kinematics of the grasp point.

    Iterates ``dq = J^T (J J^T + lambda^2 I)^-1 e`` from ``q_seed`` with a finite-difference
    Jacobian of :func:`~sb3_toss.envs.kinematics.forward_kinematics` (tool offset
    ``GRASP_DEPTH``), for a world position ``p_goal`` and rotation ``r_goal``.

    :param q_seed: start joint angles (rad); the solution stays on the seed's branch
    :param p_goal: world position of the grasp point (m)
    :param r_goal: world rotation matrix of the grasp frame
    :param base: world position of the arm base
    :param yaw: base yaw (rad)
    :param damping: lambda of the damped least squares
    :param tol: stop when the pose error norm (m and rad mixed) falls below this
    :param max_iter: iteration cap
    :raises ValueError: when the pose is out of reach (error above 1 mm after ``max_iter``)
    """
    q = np.asarray(q_seed, dtype=float).copy()
    eps = 1e-6
    lam2 = damping**2
    for _ in range(max_iter):
        e = _pose_error(q, p_goal, r_goal, base, yaw)
        if float(np.linalg.norm(e)) < tol:
            return q
        jac = np.empty((6, 6))
        for j in range(6):
            dq = np.zeros(6)
            dq[j] = eps
            jac[:, j] = (e - _pose_error(q + dq, p_goal, r_goal, base, yaw)) / eps
        q = q + jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(6), e)
    e = _pose_error(q, p_goal, r_goal, base, yaw)
    if float(np.linalg.norm(e[:3])) > 1e-3 or float(np.linalg.norm(e[3:])) > 1e-2:
        raise ValueError(f"grasp pose {np.round(p_goal, 3).tolist()} is out of the arm's reach")
    return q


# --------------------------------------------------------------------------- straight lines


@dataclass(frozen=True)
class LineMove:
    """A straight vertical line of the grasp point as a joint trajectory with a time law.

    Joint angles are interpolated between inverse-kinematics waypoints; the path follows a
    trapezoidal (or triangular) Cartesian speed profile, slowed if a joint would exceed the
    UR5e speed limit.
    """

    waypoints: np.ndarray  # (n, 6) joint angles at s = 0 .. 1
    length: float
    speed: float
    acceleration: float

    @property
    def duration(self) -> float:
        v, a, d = self.speed, self.acceleration, self.length
        if d <= v * v / a:
            return 2.0 * math.sqrt(d / a)
        return d / v + v / a

    def _s(self, t: float) -> tuple[float, float]:
        """Path fraction and its rate at time ``t``."""
        v, a, d = self.speed, self.acceleration, self.length
        if d <= 0.0:
            return 1.0, 0.0
        total = self.duration
        t = min(max(t, 0.0), total)
        v_peak = min(v, math.sqrt(a * d))
        t_acc = v_peak / a
        if t <= t_acc:
            x, xd = 0.5 * a * t * t, a * t
        elif t <= total - t_acc:
            x, xd = 0.5 * a * t_acc**2 + v_peak * (t - t_acc), v_peak
        else:
            tr = total - t
            x, xd = d - 0.5 * a * tr * tr, a * tr
        return x / d, xd / d

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        s, sd = self._s(t)
        n = len(self.waypoints) - 1
        i = min(int(s * n), n - 1)
        frac = s * n - i
        dq = self.waypoints[i + 1] - self.waypoints[i]
        return self.waypoints[i] + frac * dq, dq * n * sd


def line_move(
    q_seed: np.ndarray,
    p_from: np.ndarray,
    p_to: np.ndarray,
    r_goal: np.ndarray,
    base: np.ndarray,
    yaw: float,
    speed: float,
    acceleration: float,
    step: float,
) -> LineMove:
    """Straight line of the grasp point from ``p_from`` to ``p_to`` at fixed orientation."""
    length = float(np.linalg.norm(np.asarray(p_to) - np.asarray(p_from)))
    n = max(2, math.ceil(length / step) + 1)
    q = np.asarray(q_seed, dtype=float)
    waypoints = []
    for s in np.linspace(0.0, 1.0, n):
        q = solve_ik(q, p_from + s * (p_to - p_from), r_goal, base, yaw)
        waypoints.append(q)
    wp = np.array(waypoints)
    # Largest joint change per unit of path length: the joint speed at Cartesian speed v is
    # v times this, which must stay under the UR5e limit.
    per_metre = float(np.max(np.abs(np.diff(wp, axis=0)))) * (n - 1) / max(length, 1e-9)
    if per_metre * speed > MAX_JOINT_SPEED:
        speed = MAX_JOINT_SPEED / per_metre
    return LineMove(wp, length, speed, acceleration)


# --------------------------------------------------------------------------- the placement


def _seed_configuration(world: World, target_xy: np.ndarray) -> np.ndarray:
    """An elbow-up, tool-down configuration aimed at the slot: the IK's starting guess."""
    arm = world.arm
    q1 = arm.aim(target_xy)
    q2, q3 = -2.2, 1.6
    return arm.configuration(q1, np.array([q2, q3, -math.pi / 2 - (q2 + q3)]))


def place_targets(
    world: World,
    slot: tuple[int, int],
    grasp: GraspState,
    occupied: set[tuple[int, int]],
    settings: PlaceSettings,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]]:
    """Grasp-point positions above the slot and at release, the grasp rotation, and the
    box's pose in the grasp frame.

    The grasp frame is tilted against the gripper angle, so the box arrives upright and
    square to the container whatever the grasp was (the picker knows its grasp).
    """
    sim, obj = world.sim, world.obj
    rel = box_in_grasp(obj, grasp, sim)
    r_rel = sim.rotation(rel[1])
    # Box upright with its width along world x: R_grasp @ R_rel = I.
    r_goal = r_rel.T
    grid = world.grid
    target = grid.slot_center(*slot)
    top_of_neighbours = SHELF_HEIGHT + max(obj.height, WALL_HEIGHT)
    z_above = top_of_neighbours + settings.approach_clearance + obj.height / 2
    # The fingers close along world y, 16 mm thick beside a box that has 6 mm to spare on
    # each side: they may not go down beside a neighbour (or a wall) along y. The box is let
    # go once the finger tips are just above the higher of the two, and drops the rest.
    row, col = slot
    beside = 0.0
    for c in (col - 1, col + 1):
        if not 0 <= c < grid.cols:
            beside = max(beside, WALL_HEIGHT)
        elif (row, c) in occupied:
            beside = max(beside, obj.height)
    tips_above_bottom = obj.height - grasp.vertical - FINGER_TIP_BELOW_GRASP
    gap = max(settings.release_gap, beside + settings.finger_clearance - tips_above_bottom)
    z_release = SHELF_HEIGHT + gap + obj.height / 2

    def grasp_point(z: float) -> np.ndarray:
        return np.array([target[0], target[1], z]) - r_goal @ rel[0]

    return grasp_point(z_above), grasp_point(z_release), r_goal, rel


def execute_place(
    world: World,
    slot: tuple[int, int],
    grasp: GraspState,
    neighbours: dict[tuple[int, int], int] | None = None,
    settings: PlaceSettings = PlaceSettings(),
) -> TossOutcome:
    """Place the held box into ``slot``: above it, lower carefully, open, retreat.

    The world must already hold the neighbours (``World.reset``). Motion time counts the
    pick, the transfer from the pick station to above the slot, the lowering, the opening,
    the retreat and the return, under the same limits as the toss.
    """
    if not isinstance(world.arm, Arm):
        raise UsageError("a placement needs the full arm: World(..., arm='full')")
    sim, arm, obj, grid = world.sim, world.arm, world.obj, world.grid
    neighbours = neighbours or {}
    dt = sim.timestep
    target = grid.slot_center(*slot)
    p_above, p_release, r_goal, rel = place_targets(world, slot, grasp, set(neighbours), settings)
    base, yaw = arm.base, arm.yaw
    acc = settings.cartesian_acceleration
    step = settings.waypoint_step
    try:
        q_above = solve_ik(_seed_configuration(world, target), p_above, r_goal, base, yaw)
        lower = line_move(
            q_above, p_above, p_release, r_goal, base, yaw, settings.lower_speed, acc, step
        )
    except ValueError:
        # A slot the arm cannot reach with the tool down is a failed placement, not an
        # error: PT can still reach it, which is one reason to toss.
        return TossOutcome(
            released=False,
            d_x=math.inf,
            d_y=math.inf,
            d_z=0.0,
            theta_roll=0.0,
            theta_yaw=0.0,
            motion_time=pick_time(obj),
            failure="out of reach",
            mode="PP",
        )
    q_release = lower.waypoints[-1]
    # The retreat retraces the lowering's line, up at the faster speed.
    retreat = LineMove(lower.waypoints[::-1].copy(), lower.length, settings.retreat_speed, acc)
    box = world.held_box

    arm.reset(q_above, finger_half=obj.depth / 2 + 0.001)
    arm.attach(box, rel, 2.0 * PAD_FRICTION * grip_force(grasp.width, obj.depth))
    sim.wake(box)
    start_xy = {b: sim.pose(b)[0][:2] for b in neighbours.values()}
    direction = arm.toss_direction(arm.aim(target))
    lateral = np.array([-direction[1], direction[0], 0.0])

    roll = yaw_rot = 0.0
    touched: set[int] = set()
    finger_contact = False
    released = False
    k = 0

    def advance(drive) -> None:
        nonlocal roll, yaw_rot, finger_contact, k
        if drive is not None:
            arm.drive(*drive)
        sim.step()
        k += 1
        _, ang = sim.velocity(box)
        if released:
            roll += abs(float(ang @ lateral)) * dt
            yaw_rot += abs(float(ang[2])) * dt
        if k % settings.contact_every == 0:
            for body, link in sim.contact_bodies(box):
                if body in arm.bodies:
                    finger_contact = finger_contact or (released and arm.is_finger(body, link))
                else:
                    touched.add(body)

    # Lower under the motors, then give them a moment to close the tracking lag.
    for i in range(1, math.ceil(lower.duration / dt) + 1):
        advance(lower.sample(i * dt))
    for _ in range(math.ceil(settings.track_time / dt)):
        advance((q_release, np.zeros(6)))
    grasp_pos, grasp_orn = arm.grasp_pose()
    expected, _ = sim.multiply(grasp_pos, grasp_orn, *rel)
    slip = float(np.linalg.norm(sim.pose(box)[0] - expected))

    # Open a little (not to the full stroke, which would push the neighbours aside).
    arm.release()
    arm.drive_fingers((obj.depth + settings.open_by) / 2)
    released = True
    open_time = gripper_time(settings.open_by + max(0.0, obj.depth - grasp.width))
    for _ in range(max(1, math.ceil(open_time / dt))):
        advance((q_release, np.zeros(6)))
    for i in range(1, math.ceil(retreat.duration / dt) + 1):
        advance(retreat.sample(i * dt))
    resting = 0
    for _ in range(math.ceil(settings.settle_cap / dt)):
        advance((retreat.waypoints[-1], np.zeros(6)))
        lin, ang = sim.velocity(box)
        if (
            np.linalg.norm(lin) < settings.settle_speed
            and np.linalg.norm(ang) < settings.settle_spin
        ):
            resting += 1
            if resting >= 8:
                break
        else:
            resting = 0

    landing = measure_landing(world, box, slot, direction, start_xy)
    pos, orn = sim.pose(box)
    motion_time = (
        pick_time(obj)
        + transfer_time(Q_PICK, q_above)
        + lower.duration
        + settings.track_time
        + open_time
        + retreat.duration
        + transfer_time(retreat.waypoints[-1], Q_PICK)
    )
    failure = "" if landing.separated else "did not leave the gripper"
    return landing.outcome(
        world,
        neighbours,
        touched,
        roll,
        yaw_rot,
        finger_contact,
        motion_time,
        failure,
        "PP",
        {
            "lower_time": lower.duration,
            "retreat_time": retreat.duration,
            "slip_before_release": slip,
            "tilt_deg": math.degrees(math.acos(min(1.0, float(sim.rotation(orn)[2, 2])))),
        },
    )
