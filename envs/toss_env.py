"""``sb3_toss/Toss-v0``: one step is one toss of a box into a slot of the 4 x 5 grid."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sb3_toss.errors import UsageError
from sb3_toss.objects import BoxObject, custom_object, get_object
from sb3_toss.patterns import ALL_CPATTERNS, CPattern, classify_slot, parse_cpattern, side_kinds
from sb3_toss.reward import RewardConfig, reward_terms

from .clearance import CELLS, path_depths
from .relabel import TossRelabeller
from .robot import GraspState, plane_distance
from .scene import ARM_BASE_XY, Grid, World
from .toss import execute_toss

# Joint-angle grid of the toss (degrees), one row per action factor: start angles of joints
# 2, 3, 4, then their release angles. A ballistic sweep first chose ranges 30 degrees
# narrower at each end (about half of uniformly random actions landing on the container
# area). They held no steep lob to the far rows: a toss there arrived at most 78 degrees
# below the horizontal, too flat to drop between boxes. These ranges hold lobs up to 90
# degrees (a shoulder released past upright), and among boxes the steepest of them land
# 6-17 points more often than the narrower grid's in every row (``benchmarks/steep_lobs.py``).
# Swings that would bring the arm into the container are refused before they start
# (``keepout``). A model records the grid it was trained on (``sb3_toss.models.TOSS_GRID``)
# and is refused on another.
ACTION_NVEC = (28, 22, 16, 21, 15, 18)
ACTION_RANGES_DEG = (
    (-190.0, -90.0),  # start, joint 2 (shoulder)
    (10.0, 140.0),  # start, joint 3 (elbow)
    (-90.0, 30.0),  # start, joint 4 (wrist 1)
    (-150.0, -60.0),  # release, joint 2
    (10.0, 120.0),  # release, joint 3
    (-100.0, 10.0),  # release, joint 4
)
#: The grid the first versions trained on, before models recorded theirs: 30 degrees
#: narrower at each end
FIRST_RANGES_DEG = tuple((lo + 30.0, hi - 30.0) for lo, hi in ACTION_RANGES_DEG)


def action_grid() -> dict[str, list]:
    """This version's action grid as a model records it (``TossEnv.action_grid``): the bins
    and the ranges in degrees, plain JSON."""
    return {"nvec": list(ACTION_NVEC), "ranges_deg": [list(r) for r in ACTION_RANGES_DEG]}


PAPER_SLOT = (1, 2)  # the fixed target of ``paper_state=True``: an interior slot
#: The eight cells around the target (rows, columns from it) that ``observe_neighbours``
#: codes, in this order: 1 a box, 0 empty, -1 beyond the container's walls; ``cell_hits``
#: measures the same cells in the same order
NEIGHBOURHOOD = CELLS
#: The observation's shapes: the paper's state, the target-conditioned one, and that with the
#: neighbourhood (``observe_neighbours``)
OBS_SHAPES = {"paper": (4,), "target": (6,), "neighbours": (6 + len(NEIGHBOURHOOD),)}


def observes_neighbours(model: Any) -> bool:
    """Whether a toss model (anything with ``observation_space``, or none) reads the
    neighbourhood, so that whoever asks it for a toss must pass the occupancy."""
    space = getattr(model, "observation_space", None)
    return getattr(space, "shape", None) == OBS_SHAPES["neighbours"]


def action_to_angles(
    action: np.ndarray, ranges_deg: tuple[tuple[float, float], ...] | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Bins -> (start angles, release angles) of joints 2-4 in radians, on the grid over
    ``ranges_deg`` (default :data:`ACTION_RANGES_DEG`; another grid for comparisons)."""
    a = np.asarray(action, dtype=np.int64).reshape(-1)
    if a.shape != (6,) or np.any(a < 0) or np.any(a >= np.asarray(ACTION_NVEC)):
        raise UsageError(f"action {a.tolist()} is outside MultiDiscrete({list(ACTION_NVEC)})")
    ranges = ACTION_RANGES_DEG if ranges_deg is None else ranges_deg
    deg = np.array(
        [
            lo + (hi - lo) * a[i] / (n - 1)
            for i, ((lo, hi), n) in enumerate(zip(ranges, ACTION_NVEC, strict=True))
        ]
    )
    rad = np.radians(deg)
    return rad[:3], rad[3:]


@dataclass(frozen=True)
class GraspRanges:
    """Where grasp states are drawn from, per object (the picker's spread).

    :param horizontal: grasp offset along the box width, as a fraction of the width
    :param vertical: depth of the grasp below the box top (m)
    :param angle: gripper angle about the finger axis (rad)
    :param width_below: how far below the box depth the opening may be commanded (m)
    :param width_above: how far above (a grip that does not touch: it cannot hold)
    """

    horizontal: float = 0.2
    vertical: tuple[float, float] = (0.025, 0.065)
    angle: float = math.radians(10.0)
    width_below: float = 0.008
    width_above: float = 0.0005

    def bounds(self, obj: BoxObject) -> np.ndarray:
        """(4, 2) array of low/high for horizontal, vertical, angle, width."""
        v_hi = min(self.vertical[1], 0.5 * obj.height)
        return np.array(
            [
                [-self.horizontal * obj.width, self.horizontal * obj.width],
                [self.vertical[0], v_hi],
                [-self.angle, self.angle],
                [obj.depth - self.width_below, obj.depth + self.width_above],
            ]
        )


def neighbourhood_code(occupancy: np.ndarray, slot: tuple[int, int]) -> np.ndarray:
    """The :data:`NEIGHBOURHOOD` of ``slot`` in a rows x cols occupancy grid, shape (8,)."""
    rows, cols = occupancy.shape
    code = [
        (1.0 if occupancy[r, c] else 0.0) if 0 <= r < rows and 0 <= c < cols else -1.0
        for r, c in ((slot[0] + dr, slot[1] + dc) for dr, dc in NEIGHBOURHOOD)
    ]
    return np.array(code, dtype=np.float32)


def make_observation(
    grasp: GraspState,
    obj: BoxObject,
    grid: Grid,
    slot: tuple[int, int],
    paper_state: bool,
    occupancy: np.ndarray | None = None,
    frame: Grid | None = None,
) -> np.ndarray:
    """The observation ``Toss-v0`` gives for a grasp and a target slot; with ``occupancy``
    (``observe_neighbours``), the slot's :func:`neighbourhood_code` before the target.
    ``frame``: the grid whose container codes the target's position (default ``grid``); a
    model trained on another box reads the target in its own box's container.

    Public so that the arrangement run can ask a trained model where to toss.
    """
    b = GraspRanges().bounds(obj)
    raw = np.array([grasp.horizontal, grasp.vertical, grasp.angle, grasp.width])
    scaled = 2.0 * (raw - b[:, 0]) / (b[:, 1] - b[:, 0]) - 1.0
    if paper_state:
        return scaled.astype(np.float32)
    (x0, y0), (sx, sy) = (frame or grid).inner_min, (frame or grid).inner_size
    t = grid.slot_center(*slot)
    target = 2.0 * (t - (x0, y0)) / (sx, sy) - 1.0
    # The target stays last: the critic's search reads it there.
    around = [] if occupancy is None else [neighbourhood_code(np.asarray(occupancy), slot)]
    return np.concatenate([scaled, *around, target]).astype(np.float32)


def draw_grasp(obj: BoxObject, rng: np.random.Generator) -> GraspState:
    """A grasp state as the picker would make it (uniform over :class:`GraspRanges`)."""
    b = GraspRanges().bounds(obj)
    return GraspState(*map(float, rng.uniform(b[:, 0], b[:, 1])))


def middle_grasp(obj: BoxObject) -> GraspState:
    """The grasp state at the middle of every range of :class:`GraspRanges`."""
    return GraspState(*map(float, GraspRanges().bounds(obj).mean(axis=1)))


class TossEnv(gym.Env):
    """Learn the toss: observe the grasp (and target), choose the joint angles, toss once.

    Observation (``Box(-1, 1)``): the paper's four grasp values (horizontal and vertical
    grasp position on the box, gripper angle, opening width), each scaled from its range to
    [-1, 1], followed by the target slot's (x, y) relative to the arm base, scaled from the
    container's extent. ``paper_state=True`` drops the target (4 values) and tosses at one
    fixed slot. Action: ``MultiDiscrete([28, 22, 16, 21, 15, 18])``, see
    :data:`ACTION_RANGES_DEG`. Reward: paper eqs. 2-5 (``RewardConfig(mode="prior")`` for
    the prior-knowledge stage). Every step draws a new grasp; every reset a new target slot
    and neighbourhood, by default a C-pattern drawn uniformly from the 12.

    :param object_name: ``"O1"``..``"U3"``; ignored when ``size_mm`` is given
    :param size_mm: custom box (width, depth, height) in millimetres
    :param paper_state: the paper's exact 4-value observation, one fixed target slot
    :param target_slot: the fixed slot for ``paper_state`` (default an interior slot)
    :param cpattern: always use this C-pattern (label) instead of a random mix
    :param neighbours: ``False``: never a movable neighbour; the slot is drawn uniformly from
        the 20 and its C-pattern follows from its walls (C1F1M0, C2F2M0 or C3F3M0)
    :param fill: probability that each slot not next to the target holds a box (boxes a toss
        can meet on its way, as in the task determinator's scenes; 0: only the neighbours)
    :param observe_neighbours: the observation also codes the eight cells around the target
        (:data:`NEIGHBOURHOOD`, before the target: 14 values), so that a tosser can toss
        differently among boxes
    :param reward_config: reward weights and thresholds
    :param episode_length: tosses per episode (truncation), 30 in the paper
    :param render_mode: ``None``, ``"rgb_array"`` (the scene after the last toss) or
        ``"rgb_array_list"`` (the frames of the last toss, ``render_fps`` per simulated
        second: what Gymnasium's ``RecordVideo`` turns into a video of the swing)
    :param arm: ``"hand"`` (default, the fast toss: the gripper alone moved along the arm's
        kinematics) or ``"full"`` (the articulated arm under joint motors); see
        :class:`~sb3_toss.envs.scene.World`
    :param cell_hits: ``info["cell_hits"]`` (16 values,
        :func:`~sb3_toss.envs.clearance.path_depths`): how deep the box's path reached into a box standing in each of the
        eight cells around the slot, in flight then on the shelf, NaN outside the grid
        (about a tenth more time per toss)
    """

    #: ``render_fps``: frames per simulated second of ``"rgb_array_list"`` (the simulated
    #: part of a toss, swing to rest, takes about 0.5-2 s); the video plays in real time
    metadata = {"render_modes": ["rgb_array", "rgb_array_list"], "render_fps": 60}

    def __init__(
        self,
        object_name: str = "O1",
        size_mm: tuple[float, float, float] | None = None,
        paper_state: bool = False,
        target_slot: tuple[int, int] | None = None,
        cpattern: str | None = None,
        neighbours: bool = True,
        fill: float = 0.0,
        observe_neighbours: bool = False,
        reward_config: RewardConfig | None = None,
        episode_length: int = 30,
        render_mode: str | None = None,
        arm: str = "hand",
        cell_hits: bool = False,
    ) -> None:
        super().__init__()
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise UsageError(
                f"render_mode={render_mode!r}: expected None, 'rgb_array' or 'rgb_array_list'"
            )
        if isinstance(episode_length, bool) or int(episode_length) < 1:
            raise UsageError(f"episode_length={episode_length} must be at least 1")
        self.obj = custom_object(*size_mm) if size_mm is not None else get_object(object_name)
        self.paper_state = bool(paper_state)
        self.reward_config = reward_config or RewardConfig()
        self.episode_length = int(episode_length)
        self.render_mode = render_mode
        if not isinstance(cell_hits, bool):
            raise UsageError(f"cell_hits={cell_hits!r} must be true or false")
        self.cell_hits = cell_hits
        self._frames: list[np.ndarray] = []
        self.fixed_pattern = parse_cpattern(cpattern) if cpattern is not None else None
        if cpattern is not None and not neighbours:
            raise UsageError(f"cpattern={cpattern!r} and neighbours=False: choose one")
        self.neighbours = bool(neighbours)
        if observe_neighbours and self.paper_state:
            raise UsageError("observe_neighbours=True needs the target: paper_state=False")
        self.observe_neighbours = bool(observe_neighbours)
        if isinstance(fill, bool) or not isinstance(fill, (int, float)) or not 0.0 <= fill <= 1.0:
            raise UsageError(f"fill={fill!r} must be a probability in [0, 1]")
        self.fill = float(fill)
        # Without fill only the target's four neighbours are ever in the container.
        self.world = World(self.obj, arm=arm, max_boxes=4 if self.fill == 0.0 else None)
        grid = self.world.grid
        self.target_slot = tuple(target_slot) if target_slot is not None else None
        if self.paper_state and self.target_slot is None:
            self.target_slot = PAPER_SLOT
        if self.target_slot is not None:
            grid.slot_center(*self.target_slot)  # validates the slot
        state = "paper" if self.paper_state else "target"
        shape = OBS_SHAPES["neighbours" if self.observe_neighbours else state]
        self.observation_space = spaces.Box(-1.0, 1.0, shape=shape, dtype=np.float32)
        self.action_space = spaces.MultiDiscrete(ACTION_NVEC)
        #: what a model trained here records (``BranchingDQN`` reads it through its VecEnv)
        self.action_grid = action_grid()
        self._slot: tuple[int, int] = PAPER_SLOT
        self._occupancy = np.zeros((grid.rows, grid.cols), dtype=bool)
        self._pattern: CPattern = ALL_CPATTERNS[0]
        self._grasp = GraspState(0.0, 0.04, 0.0, self.obj.depth)
        self._steps = 0

    # -- scene -----------------------------------------------------------------------
    def _n_walls(self, slot: tuple[int, int]) -> int:
        return side_kinds(np.zeros_like(self._occupancy), *slot).count("wall")

    def _draw_scene(self, pattern: CPattern | None, slot: tuple[int, int] | None) -> None:
        rng = self.np_random
        grid = self.world.grid
        if slot is None and pattern is None and not self.neighbours:
            slot = (int(rng.integers(grid.rows)), int(rng.integers(grid.cols)))
        if slot is None:
            if pattern is None:
                pattern = ALL_CPATTERNS[int(rng.integers(len(ALL_CPATTERNS)))]
            slots = [
                (r, c)
                for r in range(grid.rows)
                for c in range(grid.cols)
                if self._n_walls((r, c)) == pattern.n_walls
            ]
            slot = slots[int(rng.integers(len(slots)))]
        allowed = [p for p in ALL_CPATTERNS if p.n_walls == self._n_walls(slot)]
        if pattern is None and not self.neighbours:
            pattern = next(p for p in allowed if p.n_movable == 0)
        elif pattern is None:
            pattern = allowed[int(rng.integers(len(allowed)))]
        elif pattern not in allowed:
            raise UsageError(
                f"C-pattern {pattern.name} is impossible at slot {slot}: "
                f"possible there: {', '.join(p.name for p in allowed)}"
            )
        # Only the four neighbours touch the target; boxes further away would only cost
        # simulation time.
        occ = np.zeros_like(self._occupancy)
        free_sides = [
            (slot[0] + dr, slot[1] + dc)
            for (dr, dc), kind in zip(
                ((-1, 0), (1, 0), (0, -1), (0, 1)), side_kinds(occ, *slot), strict=True
            )
            if kind != "wall"
        ]
        for i in rng.choice(len(free_sides), size=pattern.n_movable, replace=False):
            occ[free_sides[int(i)]] = True
        if self.fill > 0.0:
            # Every slot beyond the target's four sides, at random; the C-pattern is unchanged.
            (r0, c0), (rows, cols) = slot, occ.shape
            far = np.abs(np.arange(rows)[:, None] - r0) + np.abs(np.arange(cols)[None, :] - c0) > 1
            occ |= far & (rng.random((rows, cols)) < self.fill)
        assert classify_slot(occ, *slot) == pattern
        self._slot, self._pattern, self._occupancy = slot, pattern, occ

    def _draw_grasp(self) -> None:
        self._grasp = draw_grasp(self.obj, self.np_random)

    def _obs(self) -> np.ndarray:
        return make_observation(
            self._grasp,
            self.obj,
            self.world.grid,
            self._slot,
            self.paper_state,
            self._occupancy if self.observe_neighbours else None,
        )

    @property
    def task(self) -> tuple[tuple[int, int], np.ndarray, GraspState]:
        """The next toss's target slot, grid occupancy and grasp state."""
        return self._slot, self._occupancy.copy(), self._grasp

    def relabeller(self) -> TossRelabeller:
        """What :class:`~sb3_toss.envs.relabel.RelabelReplayBuffer` needs to aim this env's
        logged tosses at other slots (target-conditioned observation, eq. 2 reward only)."""
        if self.paper_state:
            raise UsageError("relabelling needs the target in the observation: paper_state=False")
        if self.reward_config.mode != "main":
            raise UsageError(
                f"relabelling recomputes eq. 2 only, not the {self.reward_config.mode!r} reward"
            )
        return TossRelabeller(self.obj, self.reward_config)

    # -- gymnasium API ------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """New target slot and neighbourhood, new grasp.

        ``options``: ``{"cpattern": "C3F1M2"}`` asks for a C-pattern, ``{"slot": (r, c)}``
        for a slot (both may be given).
        """
        super().reset(seed=seed)
        options = options or {}
        pattern = options.get("cpattern", self.fixed_pattern)
        pattern = parse_cpattern(pattern) if pattern is not None else None
        slot = options.get("slot", self.target_slot)
        if slot is not None:
            slot = (int(slot[0]), int(slot[1]))
            self.world.grid.slot_center(*slot)
        self._draw_scene(pattern, slot)
        self._draw_grasp()
        self._steps = 0
        self._frames = []
        return self._obs(), {"cpattern": self._pattern.name, "slot": self._slot}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        start, release = action_to_angles(action)
        neighbours = self.world.reset(self._occupancy)
        on_step = None
        if self.render_mode == "rgb_array_list":
            self._frames = []
            every = max(1, round(1.0 / (self.metadata["render_fps"] * self.world.sim.timestep)))

            def on_step(k: int) -> None:
                if k % every == 0:
                    self._frames.append(self._frame())

        path: list[tuple[tuple, tuple]] | None = [] if self.cell_hits else None
        outcome = execute_toss(
            self.world,
            self._slot,
            self._grasp,
            start,
            release,
            neighbours,
            on_step=on_step,
            path=path,
        )
        terms = reward_terms(outcome, self.reward_config)
        reward = float(terms["reward"])
        info = outcome.as_info()
        info.update(terms)
        # SB3's Monitor and EvalCallback log this as rollout/ and eval/success_rate.
        info["is_success"] = bool(outcome.success)
        info.update(
            # Where the box came to rest along the swing plane, whatever slot was aimed at
            # (the landing head's target: joint 1 only turns the plane).
            landing_s=plane_distance(self.world.grid.slot_center(*self._slot), ARM_BASE_XY)
            + outcome.dx_signed,
            cpattern=self._pattern.name,
            slot=self._slot,
            grasp_horizontal=self._grasp.horizontal,
            grasp_vertical=self._grasp.vertical,
            grasp_angle=math.degrees(self._grasp.angle),
            grasp_width=self._grasp.width,
        )
        if path is not None:
            # What the crowd ranker's touch head learns (sb3_toss.envs.clearance).
            info["cell_hits"] = path_depths(path, self.obj, self.world.grid, self._slot)
        self._steps += 1
        self._draw_grasp()
        truncated = self._steps >= self.episode_length
        return self._obs(), reward, False, truncated, info

    def render(self) -> np.ndarray | list[np.ndarray] | None:
        if self.render_mode == "rgb_array":
            return self._frame()
        if self.render_mode == "rgb_array_list":
            # The last toss's frames once (Gymnasium's convention), else the scene as it is.
            frames, self._frames = self._frames or [self._frame()], []
            return frames
        return None

    def _frame(self) -> np.ndarray:
        rgb, _, _ = self.world.sim.camera(
            eye=(-0.6, -1.1, 1.3), target=(0.45, 0.0, 0.35), width=320, height=240
        )
        return rgb

    def close(self) -> None:
        self.world.close()
