"""The world: floor, pedestal, pick station, shelf, container with a 4 x 5 grid, box pool."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from sb3_toss.errors import UsageError
from sb3_toss.objects import BoxObject

from .robot import Arm, Hand, Robot
from .sim import Sim

SHELF_HEIGHT = 0.30  # placement surface (docs/design.md, section 1)
PEDESTAL_HEIGHT = 0.40
WALL_THICKNESS = 0.02
WALL_HEIGHT = 0.06
SHELF_MARGIN = 0.10  # shelf beyond the container's walls on every side
ROWS, COLS = 4, 5
# Free space around a box in its slot, per side: tight enough that neighbours matter.
SLOT_CLEARANCE = 0.006
CONTAINER_NEAR_EDGE = 0.28  # inner edge of the container nearest the arm, along x
PICK_STATION = (0.0, -0.45)
ARM_BASE_XY = (0.0, 0.0)  # the arm stands on the pedestal at the origin
PARK_ORIGIN = (-3.0, -3.0)
ARM_MODELS = ("full", "hand")

BOX_COLOR = (0.78, 0.58, 0.36, 1.0)
HELD_COLOR = (0.95, 0.45, 0.1, 1.0)
WALL_COLOR = (0.55, 0.55, 0.6, 1.0)
SHELF_COLOR = (0.45, 0.33, 0.22, 1.0)


@dataclass(frozen=True)
class Grid:
    """Slot geometry of the container for one object (W along x, D along y).

    :param obj: the object the slots are sized for
    :param rows: slots along x (away from the arm)
    :param cols: slots along y
    """

    obj: BoxObject
    rows: int = ROWS
    cols: int = COLS

    @property
    def pitch(self) -> tuple[float, float]:
        return (
            self.obj.width + 2 * SLOT_CLEARANCE,
            self.obj.depth + 2 * SLOT_CLEARANCE,
        )

    @property
    def inner_min(self) -> tuple[float, float]:
        px, py = self.pitch
        return CONTAINER_NEAR_EDGE, -0.5 * self.cols * py

    @property
    def inner_size(self) -> tuple[float, float]:
        px, py = self.pitch
        return self.rows * px, self.cols * py

    def slot_center(self, row: int, col: int) -> np.ndarray:
        """World (x, y) of a slot's centre on the shelf."""
        if not (0 <= row < self.rows and 0 <= col < self.cols):
            raise UsageError(f"slot ({row}, {col}) is outside the {self.rows} x {self.cols} grid")
        (x0, y0), (px, py) = self.inner_min, self.pitch
        return np.array([x0 + (row + 0.5) * px, y0 + (col + 0.5) * py])

    def slot_of(self, xy: np.ndarray) -> tuple[int, int] | None:
        """The slot whose cell contains ``xy``, or None outside the container."""
        (x0, y0), (px, py) = self.inner_min, self.pitch
        r, c = int(np.floor((xy[0] - x0) / px)), int(np.floor((xy[1] - y0) / py))
        return (r, c) if 0 <= r < self.rows and 0 <= c < self.cols else None

    @property
    def spacing(self) -> float:
        """Distance between adjacent slot centres (the smaller pitch): f1's zero point."""
        return min(self.pitch)


class World:
    """Builds the scene once for one object and resets it from a saved state.

    Bodies: floor, pedestal with the arm, pick table, shelf, four container walls and a
    pool of ``rows * cols + 1`` boxes (one for every slot plus the one in the hand), parked
    far away when unused. Resets restore the saved state instead of rebuilding.

    ``arm="hand"`` builds the world of the fast toss: the gripper alone, moved along the
    arm's kinematics (:class:`~sb3_toss.envs.robot.Hand`), in place of the articulated arm,
    whose links would otherwise cost most of every physics step. Such a world can toss but
    not place.

    :param obj: the object (box size) the container is sized for
    :param sim: an existing physics client, or None to create one
    :param arm: ``"full"`` (the articulated arm, needed for placements) or ``"hand"``
    :param max_boxes: the most boxes in slots at once (default: every slot); a world that
        only ever holds a target's neighbours needs four, and every body costs step time
    """

    def __init__(
        self,
        obj: BoxObject,
        sim: Sim | None = None,
        arm: str = "full",
        max_boxes: int | None = None,
    ) -> None:
        if arm not in ARM_MODELS:
            raise UsageError(f"arm={arm!r}: expected one of {', '.join(map(repr, ARM_MODELS))}")
        self.sim = sim or Sim()
        self.obj = obj
        self.arm_model = arm
        self.grid = Grid(obj)
        s = self.sim
        # Static scenery: beside the full arm, static multibodies (in maximal coordinates,
        # boxes struck by the flying box sank 10-18 mm into the shelf while the arm was in
        # the solver); without the arm, maximal coordinates, a fifth of the step cost.
        static = functools.partial(s.create_box, maximal=arm == "hand")
        self.floor = static((3.0, 3.0, 0.01), (0.0, 0.0, -0.01), friction=0.6)
        self.pedestal = static(
            (0.09, 0.09, PEDESTAL_HEIGHT / 2), (0.0, 0.0, PEDESTAL_HEIGHT / 2), rgba=WALL_COLOR
        )
        base = (*ARM_BASE_XY, PEDESTAL_HEIGHT)
        self.arm: Robot = (
            Arm(s, base)
            if arm == "full"
            else Hand(s, base, box_radius=float(np.linalg.norm(obj.half_extents)))
        )
        h = SHELF_HEIGHT
        static((0.16, 0.16, h / 2), (PICK_STATION[0], PICK_STATION[1], h / 2), rgba=SHELF_COLOR)
        (x0, y0), (sx, sy) = self.grid.inner_min, self.grid.inner_size
        t, margin = WALL_THICKNESS, SHELF_MARGIN
        self.shelf = static(
            (sx / 2 + t + margin, sy / 2 + t + margin, h / 2),
            (x0 + sx / 2, y0 + sy / 2, h / 2),
            rgba=SHELF_COLOR,
            friction=0.5,
        )
        wz = h + WALL_HEIGHT / 2
        cx, cy = x0 + sx / 2, y0 + sy / 2
        # Walls named by the grid side they bound: -row, +row, -col, +col.
        self.walls = {
            "-row": static(
                (t / 2, sy / 2 + t, WALL_HEIGHT / 2), (x0 - t / 2, cy, wz), rgba=WALL_COLOR
            ),
            "+row": static(
                (t / 2, sy / 2 + t, WALL_HEIGHT / 2), (x0 + sx + t / 2, cy, wz), rgba=WALL_COLOR
            ),
            "-col": static((sx / 2, t / 2, WALL_HEIGHT / 2), (cx, y0 - t / 2, wz), rgba=WALL_COLOR),
            "+col": static(
                (sx / 2, t / 2, WALL_HEIGHT / 2), (cx, y0 + sy + t / 2, wz), rgba=WALL_COLOR
            ),
        }
        self.wall_ids = frozenset(self.walls.values())
        half = obj.half_extents
        n_slots = self.grid.rows * self.grid.cols
        if max_boxes is not None:
            if not 0 <= max_boxes <= n_slots:
                raise UsageError(f"max_boxes={max_boxes} must be 0 to {n_slots}")
            n_slots = max_boxes
        self.pool = [
            s.create_box(half, self.park_position(i), mass=obj.mass, rgba=BOX_COLOR, ccd=True)
            for i in range(n_slots)
        ]
        # The box in the hand is a multibody: the grasp constraint is stable only on those.
        self.pool.append(
            s.create_box(
                half,
                self.park_position(n_slots),
                mass=obj.mass,
                rgba=HELD_COLOR,
                ccd=True,
                maximal=False,
            )
        )
        self.held_box = self.pool[-1]
        self.slot_boxes = self.pool[:-1]
        # At release the box hands its flight to a maximal-coordinates twin: CCD ignores
        # multibodies, and the hand's fingers never touch the held box (see
        # Hand.prepare_grasp) but must touch a released one.
        self.flyer = s.create_box(
            half, self.park_position(n_slots + 1), mass=obj.mass, rgba=HELD_COLOR, ccd=True
        )
        self.occupancy = np.zeros((self.grid.rows, self.grid.cols), dtype=bool)
        self.arm.prepare_grasp(self.held_box)
        # Parked boxes are static: resting dynamic bodies still cost solver time, asleep or
        # not. Masses are not part of a saved state, so reset() keeps them in step.
        self._dynamic: set[int] = {self.held_box}
        for b in [*self.slot_boxes, self.flyer]:
            s.set_mass(b, 0.0)
        # Where reset() lifts a body that moved, for Sim.forget_motion.
        parked = {b: self.park_position(i) for i, b in enumerate(self.slot_boxes)}
        parked[self.flyer] = self.park_position(n_slots + 1)
        self._park_above = {b: np.add(p, (0.0, 0.0, 1.0)) for b, p in parked.items()}
        self._state = s.save_state()

    def park_position(self, i: int) -> tuple[float, float, float]:
        """A spot on the floor far from the work area, one per pool box."""
        return (
            PARK_ORIGIN[0] + 0.4 * (i % 6),
            PARK_ORIGIN[1] + 0.4 * (i // 6),
            self.obj.height / 2 + 0.001,
        )

    def reset(self, occupancy: np.ndarray | None = None) -> dict[tuple[int, int], int]:
        """Restore the saved state and put a box in every occupied slot.

        :param occupancy: rows x cols bool grid; None = empty container
        :return: slot -> body id of the box placed there
        """
        # The rigid bodies that moved since the last reset forget it, then the restore puts
        # them back (the box in the hand is a multibody: it keeps no such state).
        moved = self._dynamic - {self.held_box}
        self.sim.forget_motion({b: self._park_above[b] for b in moved})
        self.sim.restore_state(self._state)
        occ = (
            np.zeros((self.grid.rows, self.grid.cols), dtype=bool)
            if occupancy is None
            else np.asarray(occupancy, dtype=bool)
        )
        self.occupancy = occ.copy()
        placed: dict[tuple[int, int], int] = {}
        if int(occ.sum()) > len(self.slot_boxes):
            raise UsageError(
                f"{int(occ.sum())} occupied slots: this world has {len(self.slot_boxes)} boxes"
            )
        for i, (r, c) in enumerate(zip(*np.nonzero(occ), strict=True)):
            placed[(int(r), int(c))] = self.slot_boxes[i]
        self.set_dynamic(set(placed.values()) | {self.held_box})
        for (r, c), body in placed.items():
            self.put_in_slot(body, r, c)
        return placed

    def hand_over(self) -> int:
        """Move the released box's flight to the maximal-coordinates twin; return it."""
        s = self.sim
        pos, orn = s.pose(self.held_box)
        lin, ang = s.velocity(self.held_box)
        self.set_dynamic((self._dynamic - {self.held_box}) | {self.flyer})
        s.set_pose(self.held_box, self.park_position(len(self.slot_boxes)))
        s.set_pose(self.flyer, pos, orn)
        s.set_velocity(self.flyer, lin, ang)
        s.wake(self.flyer)  # it may have fallen asleep at rest after an earlier toss
        return self.flyer

    def set_dynamic(self, bodies: set[int]) -> None:
        """Give ``bodies`` their mass and make every other pool box static."""
        for b in self._dynamic - bodies:
            self.sim.set_mass(b, 0.0)
        for b in bodies - self._dynamic:
            self.sim.set_mass(b, self.obj.mass)
        self._dynamic = set(bodies)

    def put_in_slot(self, body: int, row: int, col: int) -> None:
        """Set a box resting upright at a slot's centre, awake.

        It never sleeps: Bullet wakes a sleeping box when a broadphase pair joins it to a
        moving body's island, and which pairs exist depends on earlier tosses, so a toss
        among sleeping boxes depended on the tosses before it. Awake, a box costs solver
        time while it rests (``benchmarks/history_cost.py``).
        """
        x, y = self.grid.slot_center(row, col)
        self.sim.set_pose(body, (x, y, SHELF_HEIGHT + self.obj.height / 2))
        self.sim.keep_awake(body)

    def close(self) -> None:
        self.sim.close()
