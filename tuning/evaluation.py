"""A fixed evaluation set for tuning: the same grasps, slots and neighbourhoods every trial.

The tuning score cannot be the reward (the reward is what the trials change), so every trial
is judged on the task itself: each case tosses the box once with the model's greedy action
and scores where it comes to rest,

* ``f1`` (docs/design.md, section 4): 1 at the slot centre, 0 at one slot spacing or farther, linear
  between; 0 when the box ends below the placement surface (it fell off the shelf);
* ``in_slot``: the box rests upright inside its slot;
* ``success``: in slot, and every box beside it still in its own place (what success rates
  count everywhere);
* ``released``: release success (the box left the gripper and travelled forward).

The cases are drawn once from a seed: every C-pattern in turn (``n_cases / 12`` each, the
slot drawn among those with the pattern's number of walls, the movable neighbours among the
slot's free sides), and a grasp from the picker's spread. The same seed gives the same set
on every machine, so trials of a distributed study are scored alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from sb3_toss.determinator import f1_accuracy
from sb3_toss.errors import UsageError
from sb3_toss.objects import BoxObject, custom_object, get_object
from sb3_toss.patterns import ALL_CPATTERNS, side_kinds

DEFAULT_CASES = 24
DEFAULT_EVAL_SEED = 12345
_SIDES = ((-1, 0), (1, 0), (0, -1), (0, 1))


@dataclass(frozen=True)
class EvalCase:
    """One toss of the evaluation set.

    :param cpattern: label of the target slot's C-pattern
    :param slot: target (row, col)
    :param occupied: slots holding a box (the target's movable neighbours)
    :param grasp: (horizontal, vertical, angle, width) of the grasp state
    """

    cpattern: str
    slot: tuple[int, int]
    occupied: tuple[tuple[int, int], ...]
    grasp: tuple[float, float, float, float]


@dataclass(frozen=True)
class EvalResult:
    """Scores of one model on the evaluation set (means over the cases).

    :param f1: mean placement accuracy, the tuning score
    :param success_rate: fraction of tosses that succeeded (``success``)
    :param release_rate: fraction of release successes
    :param n_cases: number of cases
    """

    f1: float
    success_rate: float
    release_rate: float
    n_cases: int

    def as_dict(self) -> dict[str, Any]:
        return {
            "f1": self.f1,
            "success_rate": self.success_rate,
            "release_rate": self.release_rate,
            "n_cases": self.n_cases,
        }


def _object(object_name: str, size_mm: tuple[float, float, float] | None) -> BoxObject:
    return custom_object(*size_mm) if size_mm is not None else get_object(object_name)


def make_cases(
    obj: BoxObject,
    n_cases: int = DEFAULT_CASES,
    seed: int = DEFAULT_EVAL_SEED,
    fixed_slot: tuple[int, int] | None = None,
) -> list[EvalCase]:
    """The evaluation set: ``n_cases`` cases cycling through the C-patterns.

    :param obj: the tossed object (grasp ranges and grid depend on it)
    :param n_cases: number of cases (>= 1)
    :param seed: seed of the draw
    :param fixed_slot: always this slot (``paper_state`` models know only one target); the
        C-patterns are then those possible there
    """
    from sb3_toss.envs.scene import Grid
    from sb3_toss.envs.toss_env import draw_grasp

    if isinstance(n_cases, bool) or not isinstance(n_cases, int) or n_cases < 1:
        raise UsageError(f"n_cases={n_cases!r} must be a positive integer")
    grid = Grid(obj)
    empty = np.zeros((grid.rows, grid.cols), dtype=bool)
    slots = [(r, c) for r in range(grid.rows) for c in range(grid.cols)]
    if fixed_slot is not None:
        grid.slot_center(*fixed_slot)
        walls = side_kinds(empty, *fixed_slot).count("wall")
        patterns = [p for p in ALL_CPATTERNS if p.n_walls == walls]
    else:
        patterns = list(ALL_CPATTERNS)
    rng = np.random.default_rng(seed)
    cases = []
    for i in range(n_cases):
        pattern = patterns[i % len(patterns)]
        if fixed_slot is not None:
            slot = tuple(fixed_slot)
        else:
            fits = [s for s in slots if side_kinds(empty, *s).count("wall") == pattern.n_walls]
            slot = fits[int(rng.integers(len(fits)))]
        free = [
            (slot[0] + dr, slot[1] + dc)
            for (dr, dc), kind in zip(_SIDES, side_kinds(empty, *slot), strict=True)
            if kind != "wall"
        ]
        chosen = rng.choice(len(free), size=pattern.n_movable, replace=False)
        occupied = tuple(sorted(free[int(k)] for k in chosen))
        g = draw_grasp(obj, rng)
        cases.append(
            EvalCase(
                cpattern=pattern.name,
                slot=(int(slot[0]), int(slot[1])),
                occupied=occupied,
                grasp=(g.horizontal, g.vertical, g.angle, g.width),
            )
        )
    return cases


class Evaluator:
    """Scores models on a fixed evaluation set in a world of its own.

    The world is built on first use and kept (one per process); the object is not
    picklable once it has a world, so build it where it is used.

    :param object_name: object of the model (``O1``...)
    :param size_mm: custom box instead of ``object_name``
    :param paper_state: the model observes the paper's 4 values (one fixed target slot)
    :param n_cases: size of the evaluation set
    :param seed: seed of the evaluation set
    """

    def __init__(
        self,
        object_name: str = "O1",
        size_mm: tuple[float, float, float] | None = None,
        paper_state: bool = False,
        n_cases: int = DEFAULT_CASES,
        seed: int = DEFAULT_EVAL_SEED,
    ) -> None:
        from sb3_toss.envs.toss_env import PAPER_SLOT

        self.obj = _object(object_name, size_mm)
        self.paper_state = bool(paper_state)
        self.cases = make_cases(
            self.obj, n_cases, seed, fixed_slot=PAPER_SLOT if self.paper_state else None
        )
        self._world = None

    @classmethod
    def for_config(cls, config, n_cases: int = DEFAULT_CASES, seed: int = DEFAULT_EVAL_SEED):
        """An evaluator matching a :class:`~sb3_toss.training.TrainConfig`."""
        return cls(config.object_name, config.size_mm, config.paper_state, n_cases, seed)

    @property
    def world(self):
        if self._world is None:
            from sb3_toss.envs.scene import World

            self._world = World(self.obj)
        return self._world

    def toss_case(self, model, case: EvalCase) -> dict[str, Any]:
        """Toss one case with the model's greedy action; the scores of that toss."""
        from sb3_toss.envs.robot import GraspState
        from sb3_toss.envs.scene import SHELF_HEIGHT
        from sb3_toss.envs.toss import execute_toss
        from sb3_toss.envs.toss_env import action_to_angles, make_observation, observes_neighbours

        world = self.world
        grasp = GraspState(*case.grasp)
        occupancy = np.zeros((world.grid.rows, world.grid.cols), dtype=bool)
        for r, c in case.occupied:
            occupancy[r, c] = True
        # A model trained with observe_neighbours reads the cells around the slot too.
        around = occupancy if observes_neighbours(model) else None
        obs = make_observation(grasp, self.obj, world.grid, case.slot, self.paper_state, around)
        action, _ = model.predict(obs, deterministic=True)
        start, release = action_to_angles(action)
        neighbours = world.reset(occupancy)
        outcome = execute_toss(world, case.slot, grasp, start, release, neighbours)
        distance = outcome.distance
        on_shelf = outcome.d_z >= SHELF_HEIGHT
        f1 = (
            f1_accuracy(distance, world.grid.spacing)
            if on_shelf and math.isfinite(distance)
            else 0.0
        )
        return {
            "f1": f1,
            "in_slot": bool(outcome.in_slot),
            "success": bool(outcome.success),
            "released": bool(outcome.released),
            "distance": distance,
            "d_z": outcome.d_z,
        }

    def evaluate(self, model) -> EvalResult:
        """Mean scores of ``model`` (anything with SB3's ``predict``) over the set."""
        rows = [self.toss_case(model, case) for case in self.cases]
        n = len(rows)
        return EvalResult(
            f1=sum(r["f1"] for r in rows) / n,
            success_rate=sum(r["success"] for r in rows) / n,
            release_rate=sum(r["released"] for r in rows) / n,
            n_cases=n,
        )

    def close(self) -> None:
        if self._world is not None:
            self._world.close()
            self._world = None

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_world"] = None
        return state
