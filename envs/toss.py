"""One toss in physics: grasp, swing, release, flight, landing -> a TossOutcome."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sb3_toss.objects import BoxObject
from sb3_toss.outcome import TossOutcome

from .keepout import path_is_clear
from .kinematics import GRASP_DEPTH, SwingProfile, swing_frames
from .robot import (
    HAND_EXTENT,
    PAD_FRICTION,
    GraspState,
    grip_force,
    gripper_time,
    swing,
    transfer_time,
)
from .scene import SHELF_HEIGHT, SLOT_CLEARANCE, World

# Arm configuration above the pick station (joints 1-6, rad): every task starts and ends
# here, so PP and PT motion times are comparable.
Q_PICK = np.array([-math.pi / 2 - 0.3, -1.75, 1.9, -1.72, -math.pi / 2, 0.0])
PICK_STROKE = 0.10  # straight-line approach to and lift from the pick station (m)
CARTESIAN_SPEED = 0.25  # m/s for the short straight-line moves near the pick station
#: ``TossOutcome.failure`` of a box that moved in the hand before release (a weak grip)
SLIPPED = "slipped before release"
#: The failure of a swing that :func:`~sb3_toss.envs.keepout.path_is_clear` rejects
PATH_BLOCKED = "path meets the container"
#: The farthest a box already in the container may be moved by a placement or toss that
#: still succeeds (m): its slot's clearance, beyond which its side leaves its slot's
#: footprint. A box landed in its slot by shoving a neighbour out of place has not arranged it.
IN_PLACE_TOLERANCE = SLOT_CLEARANCE


@dataclass(frozen=True)
class TossSettings:
    """When a toss is over and what counts as what.

    :param slip_tolerance: box displacement in the hand before release that is a slip (m)
    :param min_forward_speed: release speed along the toss direction for a toss (m/s)
    :param settle_speed: linear speed under which the box is at rest (m/s)
    :param settle_spin: angular speed under which the box is at rest (rad/s)
    :param settle_steps: consecutive resting steps that end the toss
    :param flight_cap: longest simulated time after release (s)
    :param contact_every: read the box (pose, velocity, contacts) every this many steps
        during flight; rotations are integrated over those intervals
    """

    slip_tolerance: float = 0.02
    min_forward_speed: float = 0.1
    settle_speed: float = 0.03
    settle_spin: float = 0.5
    settle_steps: int = 8
    flight_cap: float = 2.0
    contact_every: int = 2


def pick_time(obj: BoxObject) -> float:
    """Approach, close on the box, lift: the same for PP and PT."""
    return 2 * PICK_STROKE / CARTESIAN_SPEED + gripper_time(0.14 - obj.depth)


def box_in_grasp(obj: BoxObject, grasp: GraspState, sim) -> tuple[np.ndarray, np.ndarray]:
    """Pose of the box in the grasp frame for a grasp state.

    The tool points down with the fingers along world y; the box stands upright (its
    height along -tool z), its width along -tool x, tilted by the gripper angle about the
    finger axis.
    """
    orn = sim.quaternion((0.0, math.pi + grasp.angle, 0.0))
    grasp_in_box = np.array([grasp.horizontal, 0.0, obj.height / 2 - grasp.vertical])
    rot = sim.rotation(orn)
    return -rot @ grasp_in_box, orn


def lowest_point(sim, obj: BoxObject, pos: np.ndarray, orn: np.ndarray) -> float:
    rot = sim.rotation(orn)
    return float(pos[2] - np.abs(rot[2]) @ np.asarray(obj.half_extents))


@dataclass(frozen=True)
class Landing:
    """Where a released box came to rest, in the target slot's frame."""

    dx: float
    dy: float
    d_z: float
    in_slot: bool
    separated: bool
    push: float
    fits: bool = False

    @property
    def success(self) -> bool:
        """In its slot, and every box that stood in the container is still in its place."""
        return self.in_slot and self.push <= IN_PLACE_TOLERANCE

    def outcome(
        self,
        world: World,
        neighbours: dict[tuple[int, int], int],
        touched: set[int],
        roll: float,
        yaw: float,
        finger_contact: bool,
        motion_time: float,
        failure: str,
        mode: str,
        extra: dict[str, float],
    ) -> TossOutcome:
        """The outcome record of a toss or placement that ended in this landing.

        ``roll`` and ``yaw`` are accumulated rotations in radians, ``touched`` the bodies
        the box met after release.
        """
        return TossOutcome(
            released=not failure,
            d_x=abs(self.dx),
            d_y=abs(self.dy),
            d_z=self.d_z,
            theta_roll=math.degrees(roll),
            theta_yaw=math.degrees(yaw),
            dx_signed=self.dx,
            dy_signed=self.dy,
            neighbour_contacts=len(touched & set(neighbours.values())),
            wall_contacts=len(touched & world.wall_ids),
            neighbour_push=self.push,
            finger_contact=finger_contact,
            motion_time=motion_time,
            in_slot=self.in_slot,
            fits=self.fits,
            success=self.success,
            failure=failure,
            mode=mode,
            extra=extra,
        )


def measure_landing(
    world: World,
    box: int,
    slot: tuple[int, int],
    direction: np.ndarray,
    start_xy: dict[int, np.ndarray],
) -> Landing:
    """Landing errors along ``direction`` (X) and across it (Y), landing height, whether the
    box rests upright in its slot, whether it left the gripper, and the largest horizontal
    push of a neighbour from ``start_xy``. Shared by the toss and the placement."""
    sim, obj, grid = world.sim, world.obj, world.grid
    pos, orn = sim.pose(box)
    grasp_pos, _ = world.arm.grasp_pose()
    delta = pos[:2] - grid.slot_center(*slot)
    low = lowest_point(sim, obj, pos, orn)
    rot = sim.rotation(orn)
    upright = rot[2, 2] > math.cos(math.radians(20))
    in_slot = bool(
        grid.slot_of(pos[:2]) == tuple(slot) and upright and abs(low - SHELF_HEIGHT) < 0.015
    )
    # The box's horizontal extent in the grid frame (its corners' reach from its centre): it
    # fits if it stays short of a box standing at the centre of any slot beside it.
    reach = np.abs(rot[:2]) @ np.asarray(obj.half_extents)
    margin = np.asarray(grid.pitch) / 2 + SLOT_CLEARANCE
    return Landing(
        dx=float(delta @ direction),
        dy=float(delta @ np.array([-direction[1], direction[0]])),
        d_z=round(low, 2),  # centimetre resolution: contact slop is not "fell off"
        in_slot=in_slot,
        fits=in_slot and bool(np.all(np.abs(delta) + reach <= margin)),
        separated=float(np.linalg.norm(pos - grasp_pos)) > 0.5 * obj.height + 0.05,
        push=max(
            (float(np.linalg.norm(sim.pose(b)[0][:2] - xy)) for b, xy in start_xy.items()),
            default=0.0,
        ),
    )


def _clear(world: World, profile: SwingProfile, rel: tuple, occupied: set[tuple[int, int]]) -> bool:
    arm, sim = world.arm, world.sim
    rel_rot = sim.rotation(rel[1])
    return path_is_clear(
        profile,
        sim.timestep,
        tuple(arm.base),
        arm.yaw,
        HAND_EXTENT,
        (rel[0], rel_rot),
        world.obj,
        world.grid,
        occupied,
    )


def swing_is_clear(
    world: World,
    slot: tuple[int, int],
    grasp: GraspState,
    start_angles: np.ndarray,
    release_angles: np.ndarray,
    occupied: set[tuple[int, int]],
) -> bool:
    """Whether :func:`execute_toss` would run this swing into ``slot`` with boxes standing
    in ``occupied`` (no physics: the keep-out check alone)."""
    arm = world.arm
    q1 = arm.aim(world.grid.slot_center(*slot))
    profile = swing(
        arm.configuration(q1, np.asarray(start_angles, dtype=float)),
        arm.configuration(q1, np.asarray(release_angles, dtype=float)),
    )
    return _clear(world, profile, box_in_grasp(world.obj, grasp, world.sim), occupied)


def refused(
    world: World,
    slot: tuple[int, int],
    direction: np.ndarray,
    q_start: np.ndarray,
    box_in_grasp: tuple[np.ndarray, np.ndarray],
    motion_time: float,
    swing_time: float,
) -> TossOutcome:
    """The outcome of a swing rejected before it starts: nothing moves, and the box is
    counted where the arm would have held it at the start angles, never released."""
    sim, obj = world.sim, world.obj
    pos, rot, *_ = swing_frames(
        q_start[None, :], np.zeros((1, 6)), tuple(world.arm.base), world.arm.yaw
    )
    grasp_pos = pos[0] + rot[0][:, 2] * GRASP_DEPTH
    centre = grasp_pos + rot[0] @ box_in_grasp[0]
    box_rot = rot[0] @ sim.rotation(box_in_grasp[1])
    delta = centre[:2] - world.grid.slot_center(*slot)
    landing = Landing(
        dx=float(delta @ direction),
        dy=float(delta @ np.array([-direction[1], direction[0]])),
        d_z=round(float(centre[2] - np.abs(box_rot[2]) @ np.asarray(obj.half_extents)), 2),
        in_slot=False,
        separated=False,
        push=0.0,
    )
    return landing.outcome(
        world,
        {},
        set(),
        0.0,
        0.0,
        False,
        motion_time,
        PATH_BLOCKED,
        "PT",
        {  # the keys of a toss's, in its order
            "release_speed": 0.0,
            **{f"release_{a}": float(v) for a, v in zip("xyz", centre, strict=True)},
            **{f"release_v{a}": 0.0 for a in "xyz"},
            "flight_time": 0.0,
            "swing_time": swing_time,
        },
    )


def execute_toss(
    world: World,
    slot: tuple[int, int],
    grasp: GraspState,
    start_angles: np.ndarray,
    release_angles: np.ndarray,
    neighbours: dict[tuple[int, int], int] | None = None,
    settings: TossSettings = TossSettings(),
    on_step: Callable[[int], None] | None = None,
    path: list[tuple[tuple, tuple]] | None = None,
) -> TossOutcome:
    """Toss the held box into ``slot`` with joints 2-4 swinging from ``start_angles`` through
    ``release_angles`` (rad). The world must already hold the neighbours (``World.reset``).

    ``on_step(k)``, if given, is called after every physics step (e.g. to record frames).
    ``path``, if given, receives the released box's (position, quaternion) every time the
    flight loop reads it (every ``settings.contact_every`` steps).
    """
    sim, arm, obj, grid = world.sim, world.arm, world.obj, world.grid
    neighbours = neighbours or {}
    dt = sim.timestep
    target = grid.slot_center(*slot)
    q1 = arm.aim(target)
    q_start = arm.configuration(q1, np.asarray(start_angles, dtype=float))
    q_release = arm.configuration(q1, np.asarray(release_angles, dtype=float))
    profile = swing(q_start, q_release)
    box = world.held_box
    rel = box_in_grasp(obj, grasp, sim)
    q_stop, _ = profile.sample(profile.stop_time)
    motion_time = (
        pick_time(obj)
        + transfer_time(Q_PICK, q_start)
        + profile.stop_time
        + transfer_time(q_stop, Q_PICK)
    )
    direction = arm.toss_direction(q1)
    if not _clear(world, profile, rel, set(neighbours)):
        return refused(world, slot, direction, q_start, rel, motion_time, profile.release_time)

    arm.reset(q_start, finger_half=obj.depth / 2 + 0.001)
    arm.attach(box, rel, 2.0 * PAD_FRICTION * grip_force(grasp.width, obj.depth))
    sim.wake(box)
    start_xy = {b: sim.pose(b)[0][:2] for b in neighbours.values()}

    # Swing: the arm follows the time law sample by sample up to the release angles, then
    # brakes along the same path while the box flies.
    n_release = max(1, math.ceil(profile.release_time / dt))
    n_brake = math.ceil((profile.stop_time - profile.release_time) / dt)
    times = np.concatenate(
        [
            np.arange(1, n_release + 1) * dt,
            np.minimum(profile.release_time + np.arange(1, n_brake + 2) * dt, profile.stop_time),
        ]
    )
    advance = arm.follow(profile, times)
    advance(0, n_release, None, on_step)
    grasp_pos, grasp_orn = arm.grasp_pose()
    expected, _ = sim.multiply(grasp_pos, grasp_orn, *rel)
    box_pos, _ = sim.pose(box)
    slipped = float(np.linalg.norm(box_pos - expected)) > settings.slip_tolerance
    release_vel, _ = sim.velocity(box)
    lateral = np.array([-direction[1], direction[0], 0.0])
    forward_speed = float(release_vel[:2] @ direction)
    arm.release()
    box = world.hand_over()

    # Flight and landing. Plain floats here: this loop runs some 70 times a toss.
    roll = yaw = 0.0
    touched: set[int] = set()
    finger_contact = False
    resting = 0
    t = 0.0
    n_cap = int(settings.flight_cap / dt)
    lat_x, lat_y = float(lateral[0]), float(lateral[1])
    settle_speed2, settle_spin2 = settings.settle_speed**2, settings.settle_spin**2
    fallen_z = SHELF_HEIGHT - 0.05
    pos = tuple(box_pos)
    every = settings.contact_every
    k = 0
    while k < n_cap:
        # The box is read every few steps: as often as the measurements need it.
        n = min(every, n_cap - k)
        advance(n_release + k, n, pos, on_step)
        k += n
        t = k * dt
        pos, lin, ang = sim.motion(box)
        if path is not None:
            path.append((pos, sim.pose(box)[1]))
        roll += abs(ang[0] * lat_x + ang[1] * lat_y) * n * dt
        yaw += abs(ang[2]) * n * dt
        for body, link in sim.contact_bodies(box):
            if body in arm.bodies:
                finger_contact = finger_contact or arm.is_finger(body, link)
            else:
                touched.add(body)
        if pos[2] < fallen_z:
            break  # fell off the shelf: nothing more to learn from this toss
        if (
            lin[0] ** 2 + lin[1] ** 2 + lin[2] ** 2 < settle_speed2
            and ang[0] ** 2 + ang[1] ** 2 + ang[2] ** 2 < settle_spin2
        ):
            resting += n
            if resting >= settings.settle_steps and t > profile.stop_time - profile.release_time:
                break
        else:
            resting = 0

    landing = measure_landing(world, box, slot, direction, start_xy)
    failure = ""
    if slipped:
        failure = SLIPPED
    elif forward_speed < settings.min_forward_speed:
        failure = "not tossed forward"
    elif not landing.separated:
        failure = "did not leave the gripper"
    return landing.outcome(
        world,
        neighbours,
        touched,
        roll,
        yaw,
        finger_contact,
        motion_time,
        failure,
        "PT",
        {
            "release_speed": float(np.linalg.norm(release_vel)),
            # The box's centre and velocity as the gripper opens (world frame).
            **{f"release_{a}": float(v) for a, v in zip("xyz", box_pos, strict=True)},
            **{f"release_v{a}": float(v) for a, v in zip("xyz", release_vel, strict=True)},
            "flight_time": t,
            "swing_time": profile.release_time,
        },
    )


def watched_toss(
    world: World,
    slot: tuple[int, int],
    grasp: GraspState,
    start_angles: np.ndarray,
    release_angles: np.ndarray,
    neighbours: dict[tuple[int, int], int],
) -> tuple[TossOutcome, bool]:
    """:func:`execute_toss`, and whether the robot touched the shelf, a wall or a box in the
    container after any physics step: what the keep-out check must prevent (tests and
    benchmarks watch it so; it costs a contact query per part and step)."""
    sim, arm = world.sim, world.arm
    keep_out = {world.shelf, *world.wall_ids, *neighbours.values()}
    touched = [False]

    def watch() -> None:
        touched[0] = touched[0] or any(
            b in keep_out for part in arm.bodies for b, _ in sim.contact_bodies(part)
        )

    sim.on_step = watch
    try:
        out = execute_toss(world, slot, grasp, start_angles, release_angles, neighbours)
    finally:
        sim.on_step = None
    return out, touched[0]
