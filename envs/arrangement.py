"""The Task Determinator's simulations: the 48-environment set and the 12 + 8 arrangement run.

Evaluation set (docs/design.md, section 4): 4 environments per C-pattern, 48 in all.
Environment ``j`` of C-pattern ``i`` (the fixed order of the 12) is drawn from
``numpy.random.default_rng([seed, i, j])`` with :data:`EVAL_SEED` by default: a full 4 x 5
occupancy from :func:`~sb3_toss.patterns.scene_for_pattern` (target slot with the
pattern's walls, its neighbours boxed as the pattern says, every other slot filled with
probability :data:`EVAL_FILL`), then a grasp state from
:func:`~sb3_toss.envs.toss_env.draw_grasp`. A draw identical to an earlier one of the same
pattern is redrawn (the paper excludes similar configurations). Seed 0 of an environment
uses its own grasp; seed ``s > 0`` draws another grasp from ``default_rng([seed, i, j, s])``.

Each (environment, mode, seed) is simulated once; every policy pattern is then scored from
those outcomes (:func:`~sb3_toss.determinator.score_policy_patterns`).

Arrangement run (docs/design.md, section 5): 12 boxes preplaced in random slots, the other 8
placed one at a time into a free slot chosen at random among those perception reports free;
the C-pattern of that slot (from perception) decides PP or PT by the policy pattern. A placement
succeeds when the box rests upright inside its slot. As in the paper, failures are repaired
before the next placement (every box back in its slot) and repair time is not counted.
"""

from __future__ import annotations

import math
import multiprocessing
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sb3_toss.determinator import EnvironmentOutcome, PolicyScore, score_policy_patterns
from sb3_toss.errors import UsageError
from sb3_toss.objects import BoxObject, get_object, nearest_trained
from sb3_toss.outcome import TossOutcome
from sb3_toss.patterns import ALL_CPATTERNS, CPattern, scene_for_pattern

from .perception import Perception
from .place import execute_place
from .robot import GraspState
from .scene import ARM_MODELS, Grid, World
from .toss import execute_toss
from .toss_env import (
    ACTION_NVEC,
    OBS_SHAPES,
    action_to_angles,
    draw_grasp,
    make_observation,
    observes_neighbours,
)

EVAL_SEED = 2024
EVAL_FILL = 0.5
ENVS_PER_PATTERN = 4
MODES = ("PP", "PT")
N_PREPLACED = 12


# --------------------------------------------------------------------------- environments


@dataclass(frozen=True)
class EvalEnvironment:
    """One evaluation environment: a full grid, a target slot and a grasp.

    :param env_id: index in the set
    :param cpattern: C-pattern of the target slot
    :param occupancy: rows x cols bool grid of preplaced boxes
    :param slot: the free target slot
    :param grasp: how the box to place is held (seed 0)
    :param key: the seed sequence it was drawn from, ``(seed, pattern index, j)``
    """

    env_id: int
    cpattern: CPattern
    occupancy: np.ndarray = field(repr=False)
    slot: tuple[int, int]
    grasp: GraspState
    key: tuple[int, int, int]

    def grasp_for(self, obj: BoxObject, seed: int) -> GraspState:
        """The grasp of repetition ``seed`` (seed 0: the environment's own)."""
        if seed == 0:
            return self.grasp
        return draw_grasp(obj, np.random.default_rng([*self.key, seed]))


def evaluation_set(
    obj: BoxObject,
    per_pattern: int = ENVS_PER_PATTERN,
    seed: int = EVAL_SEED,
    fill: float = EVAL_FILL,
    patterns: Sequence[CPattern] = ALL_CPATTERNS,
) -> list[EvalEnvironment]:
    """The fixed environment set: ``per_pattern`` environments per C-pattern (48 by default).

    :param obj: the box (grasp ranges depend on its size)
    :param per_pattern: environments per C-pattern
    :param seed: base seed of the set
    :param fill: occupancy probability of the slots not next to the target
    :param patterns: the C-patterns covered
    """
    if per_pattern < 1:
        raise UsageError(f"per_pattern={per_pattern} must be at least 1")
    envs: list[EvalEnvironment] = []
    for pattern in patterns:
        i = ALL_CPATTERNS.index(pattern)
        seen: set[tuple[bytes, tuple[int, int]]] = set()
        for j in range(per_pattern):
            for attempt in range(100):
                rng = np.random.default_rng(
                    [seed, i, j, 1000 + attempt] if attempt else [seed, i, j]
                )
                occ, slot = scene_for_pattern(pattern, rng=rng, fill=fill)
                if (occ.tobytes(), slot) not in seen:
                    break
            seen.add((occ.tobytes(), slot))
            grasp = draw_grasp(obj, rng)
            envs.append(EvalEnvironment(len(envs), pattern, occ, slot, grasp, (seed, i, j)))
    return envs


# --------------------------------------------------------------------------- the toss model


def check_model(model: Any, source: str = "model") -> None:
    """Raise one clear ``ValueError`` unless ``model`` acts in Toss-v0's spaces."""
    from gymnasium import spaces

    act, obs = getattr(model, "action_space", None), getattr(model, "observation_space", None)
    if not isinstance(act, spaces.MultiDiscrete) or tuple(int(n) for n in act.nvec) != ACTION_NVEC:
        raise UsageError(
            f"{source}: action space {act} is not MultiDiscrete({list(ACTION_NVEC)}) of Toss-v0"
        )
    if not isinstance(obs, spaces.Box) or obs.shape not in OBS_SHAPES.values():
        shapes = ", ".join(map(str, OBS_SHAPES.values()))
        raise UsageError(f"{source}: observation space {obs} is not Toss-v0's Box of {shapes}")


class Tosser:
    """The PT executor's brain: asks a trained model for the joint angles of a toss.

    An object without its own model uses the model of the nearest trained object (same
    category, smallest sum of squared side differences; docs/design.md, section 2).

    :param models: trained object name -> loaded model
    """

    def __init__(self, models: dict[str, Any]) -> None:
        if not models:
            raise UsageError("no toss model given")
        for name, model in models.items():
            get_object(name)
            check_model(model, f"model for {name}")
        self.models = {name.upper(): model for name, model in models.items()}

    @classmethod
    def from_paths(cls, paths: dict[str, str], loader: Callable[[str], Any]) -> Tosser:
        """Models loaded by ``loader`` (path -> object with SB3's ``predict``)."""
        return cls({name: loader(path) for name, path in paths.items()})

    def model_for(self, obj: BoxObject) -> tuple[str, Any]:
        """(trained object name, model) used to toss ``obj``."""
        if obj.name in self.models:
            return obj.name, self.models[obj.name]
        name = nearest_trained(obj, tuple(self.models))
        return name, self.models[name]

    def angles(
        self,
        obj: BoxObject,
        grid: Grid,
        slot: tuple[int, int],
        grasp: GraspState,
        occupancy: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Start and release angles of joints 2-4 for tossing ``obj`` into ``slot`` (a model
        that observes the neighbours reads them from ``occupancy``, the boxes in the slots)."""
        name, model = self.model_for(obj)
        seen = observes_neighbours(model)
        if seen and occupancy is None:
            raise UsageError("this toss model observes the neighbours: give the occupancy")
        paper_state = model.observation_space.shape == OBS_SHAPES["paper"]
        # The model knows slots by where they are in its own box's container.
        frame = None if name == obj.name else Grid(get_object(name))
        obs = make_observation(
            grasp, obj, grid, slot, paper_state, occupancy if seen else None, frame
        )
        action, _ = model.predict(obs, deterministic=True)
        return action_to_angles(np.asarray(action))


# --------------------------------------------------------------------------- simulating


def placement_distance(outcome: TossOutcome) -> float:
    """Distance that scores ``f1``: from the target if the box rests in its slot and left
    every other box in its place, else inf (a box on top of its neighbours or off the shelf
    is not at its target, and one that shoved a neighbour out of its slot broke the
    arrangement)."""
    return outcome.distance if outcome.success else math.inf


class Simulator:
    """One world and one tosser: simulates (environment, mode, seed) tasks and counts them.

    Placements and the camera use the full arm's world; tosses, with ``arm="hand"``, a
    second world of the same scene with the fast toss (see :class:`World`), reset to the
    same occupancy before each toss.

    :param obj: the box
    :param tosser: the PT executor's model(s), or anything with :meth:`Tosser.angles`'s
        signature (it is given the occupancy too); None allows PP only
    :param arm: the toss's robot, ``"hand"`` (fast, default) or ``"full"``
    """

    def __init__(self, obj: BoxObject, tosser: Tosser | None, arm: str = "hand") -> None:
        if arm not in ARM_MODELS:
            raise UsageError(f"arm={arm!r}: expected one of {', '.join(map(repr, ARM_MODELS))}")
        self.obj = obj
        self.world = World(obj)
        self.arm = arm
        self._toss_world: World | None = None
        self.tosser = tosser
        self.count = 0

    @property
    def toss_world(self) -> World:
        """The world tosses run in (built on first use)."""
        if self.arm == "full":
            return self.world
        if self._toss_world is None:
            self._toss_world = World(self.obj, arm="hand")
        return self._toss_world

    def place(
        self,
        occupancy: np.ndarray,
        slot: tuple[int, int],
        grasp: GraspState,
        mode: str,
        reset: bool = True,
    ) -> TossOutcome:
        """One placement by ``mode`` ("PP" or "PT") into ``slot`` of a grid.

        ``reset=False`` trusts that the placement world already holds ``occupancy``.
        """
        if mode not in ("PP", "PT"):
            raise UsageError(f"mode {mode!r}: expected 'PP' or 'PT'")
        if mode == "PT" and self.tosser is None:
            raise UsageError("PT needs a toss model")
        world = self.world if mode == "PP" else self.toss_world
        if reset or world is not self.world:
            neighbours = world.reset(occupancy)
        else:
            neighbours = self._neighbours(occupancy)
        self.count += 1
        if mode == "PP":
            return execute_place(world, slot, grasp, neighbours)
        start, release = self.tosser.angles(self.obj, world.grid, slot, grasp, occupancy)
        return execute_toss(world, slot, grasp, start, release, neighbours)

    def _neighbours(self, occupancy: np.ndarray) -> dict[tuple[int, int], int]:
        world = self.world
        boxes = iter(world.slot_boxes)
        return {(int(r), int(c)): next(boxes) for r, c in zip(*np.nonzero(occupancy), strict=True)}

    def __call__(self, env: EvalEnvironment, mode: str, seed: int) -> TossOutcome:
        return self.place(env.occupancy, env.slot, env.grasp_for(self.obj, seed), mode)

    def close(self) -> None:
        self.world.close()
        if self._toss_world is not None:
            self._toss_world.close()


@dataclass(frozen=True)
class WorkerSpec:
    """What a worker process needs to build its own simulators: model paths per object, the
    function that loads them (picklable: a module-level function or a partial of one) and
    the toss's robot (see :class:`Simulator`)."""

    model_paths: dict[str, str]
    arm: str = "hand"
    loader: Callable[[str], Any] | None = None


_WORKER: dict[str, Any] = {}


def _worker_init(spec: WorkerSpec) -> None:
    if spec.model_paths and spec.loader is None:
        raise UsageError("a WorkerSpec with model paths needs a loader")
    tosser = Tosser.from_paths(spec.model_paths, spec.loader) if spec.model_paths else None
    _WORKER["tosser"] = tosser
    _WORKER["arm"] = spec.arm
    _WORKER["sims"] = {}


def _worker_simulator(obj_name: str) -> Simulator:
    sims = _WORKER["sims"]
    if obj_name not in sims:
        sims[obj_name] = Simulator(get_object(obj_name), _WORKER["tosser"], _WORKER["arm"])
    return sims[obj_name]


def _worker_task(task: tuple[str, EvalEnvironment, str, int]) -> TossOutcome:
    obj_name, env, mode, seed = task
    return _worker_simulator(obj_name)(env, mode, seed)


def _worker_trial(args: tuple[str, frozenset[CPattern], int, int]) -> list[dict[str, Any]]:
    obj_name, tossed, seed, trial = args
    return arrangement_trial(_worker_simulator(obj_name), tossed, seed, trial)


def _pool(n_jobs: int, spec: WorkerSpec) -> ProcessPoolExecutor:
    # Spawned, not forked: a forked child of a process that has run torch can deadlock.
    ctx = multiprocessing.get_context("spawn")
    return ProcessPoolExecutor(n_jobs, mp_context=ctx, initializer=_worker_init, initargs=(spec,))


def _progress(iterable: Iterable, total: int, desc: str, show: bool) -> Iterable:
    if not show:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, unit="sim", leave=False)


def run_tasks(
    tasks: Sequence[tuple[str, EvalEnvironment, str, int]],
    simulators: dict[str, Callable[[EvalEnvironment, str, int], TossOutcome]] | None = None,
    spec: WorkerSpec | None = None,
    n_jobs: int = 1,
    progress: bool = False,
    desc: str = "simulating",
) -> list[TossOutcome]:
    """Simulate ``(object, environment, mode, seed)`` tasks, each once, in order.

    With ``n_jobs == 1`` the given ``simulators`` (object name -> callable) run them here;
    with more, ``n_jobs`` processes each build their own worlds from ``spec``.
    """
    if n_jobs < 1:
        raise UsageError(f"n_jobs={n_jobs} must be at least 1")
    if n_jobs == 1:
        if simulators is None:
            raise UsageError("run_tasks with n_jobs=1 needs simulators")
        it = (simulators[o](env, mode, seed) for o, env, mode, seed in tasks)
        return list(_progress(it, len(tasks), desc, progress))
    if spec is None:
        raise UsageError("run_tasks with n_jobs > 1 needs a WorkerSpec")
    with _pool(n_jobs, spec) as pool:
        it = pool.map(_worker_task, tasks, chunksize=4)
        return list(_progress(it, len(tasks), desc, progress))


def outcome_row(obj: str, env: EvalEnvironment, mode: str, seed: int, out: TossOutcome) -> dict:
    row = {
        "object": obj,
        "env_id": env.env_id,
        "cpattern": env.cpattern.name,
        "slot": f"{env.slot[0]},{env.slot[1]}",
        "seed": seed,
    }
    info = out.as_info()
    info["mode"] = mode
    row.update(info)
    return row


def environment_outcomes(
    envs: Sequence[EvalEnvironment],
    seeds: Sequence[int],
    outcomes: dict[tuple[int, str, int], TossOutcome],
    spacing: float,
    retry_failed: bool = False,
) -> list[EnvironmentOutcome]:
    """One :class:`EnvironmentOutcome` per (environment, seed) from the PP and PT outcomes.

    :param retry_failed: charge a failed toss the time of the PP that has to follow it (the
        box must still reach its slot). Without it (False) f2 counts motion time only: then a toss
        never lowers f1 + f2 (f1 loses at most 1/N, f2 gains 1/N) and all-PT always wins;
        with the retry a toss pays off only where it succeeds about half the time or more.
    """
    result = []
    for seed in seeds:
        for env in envs:
            pp, pt = outcomes[(env.env_id, "PP", seed)], outcomes[(env.env_id, "PT", seed)]
            result.append(
                EnvironmentOutcome(
                    env_id=env.env_id,
                    cpattern=env.cpattern,
                    pp_distance=placement_distance(pp),
                    pp_time=pp.motion_time,
                    pt_distance=placement_distance(pt),
                    pt_time=pt.motion_time,
                    spacing=spacing,
                    pt_repair_time=pp.motion_time if retry_failed and not pt.success else 0.0,
                )
            )
    return result


# --------------------------------------------------------------------------- arrangement run


def arrangement_trial(
    sim: Simulator,
    tossed: frozenset[CPattern],
    seed: int,
    trial: int,
    n_preplaced: int = N_PREPLACED,
    use_perception: bool = True,
) -> list[dict[str, Any]]:
    """One arrangement run: ``n_preplaced`` boxes at random, then fill the rest one by one.

    :param sim: the simulator (world + tosser)
    :param tossed: C-patterns the policy pattern tosses (PT); the rest are placed (PP)
    :param seed: base seed; the trial draws from ``default_rng([seed, trial])``
    :param trial: trial index
    :param n_preplaced: boxes preplaced at random
    :param use_perception: choose the slot and its C-pattern from the camera (else from the
        true occupancy)
    :return: one row per placement
    """
    world = sim.world
    grid = world.grid
    n_slots = grid.rows * grid.cols
    if not 0 <= n_preplaced < n_slots:
        raise UsageError(f"n_preplaced={n_preplaced} must be 0 to {n_slots - 1}")
    rng = np.random.default_rng([seed, trial])
    occ = np.zeros((grid.rows, grid.cols), dtype=bool)
    occ.flat[rng.choice(n_slots, size=n_preplaced, replace=False)] = True
    perception = Perception(world) if use_perception else None
    rows = []
    for step in range(n_slots - n_preplaced):
        # Repair: every box back in its slot before the robot looks (not timed).
        world.reset(occ)
        if perception is not None:
            estimate = perception.perceive()
            free = estimate.free_slots
            patterns = estimate.cpatterns()
        else:
            from sb3_toss.patterns import classify_slot

            free = [(int(r), int(c)) for r, c in zip(*np.nonzero(~occ), strict=True)]
            patterns = {s: classify_slot(occ, *s) for s in free}
        truly_free = [s for s in free if not occ[s]]
        if not truly_free:
            raise RuntimeError("perception reports no free slot although some are free")
        slot = truly_free[int(rng.integers(len(truly_free)))]
        pattern = patterns[slot]
        mode = "PT" if pattern in tossed else "PP"
        grasp = draw_grasp(world.obj, rng)
        out = sim.place(occ, slot, grasp, mode, reset=False)
        rows.append(
            {
                "trial": trial,
                "step": step,
                "slot": f"{slot[0]},{slot[1]}",
                "cpattern": pattern.name,
                "mode": mode,
                "success": bool(out.success),
                "motion_time": out.motion_time,
                "distance": out.distance,
                "neighbour_push": out.neighbour_push,
                "perception_ok": bool((estimate.occupancy == occ).all()) if perception else True,
            }
        )
        occ[slot] = True
    return rows


def run_trials(
    obj_name: str,
    tossed: frozenset[CPattern],
    trials: int,
    seed: int,
    simulator: Simulator | None = None,
    spec: WorkerSpec | None = None,
    n_jobs: int = 1,
    progress: bool = False,
    desc: str = "arranging",
) -> list[dict[str, Any]]:
    """Run ``trials`` arrangement trials; rows of every placement."""
    if trials < 1:
        raise UsageError(f"trials={trials} must be at least 1")
    args = [(obj_name, tossed, seed, t) for t in range(trials)]
    if n_jobs == 1:
        if simulator is None:
            raise UsageError("run_trials with n_jobs=1 needs a simulator")
        it = (arrangement_trial(simulator, tossed, seed, t) for t in range(trials))
        batches = list(_progress(it, trials, desc, progress))
    else:
        if spec is None:
            raise UsageError("run_trials with n_jobs > 1 needs a WorkerSpec")
        with _pool(n_jobs, spec) as pool:
            batches = list(_progress(pool.map(_worker_trial, args), trials, desc, progress))
    return [row for batch in batches for row in batch]


def evaluate_policy_patterns(
    obj_name: str,
    envs: Sequence[EvalEnvironment],
    seeds: Sequence[int],
    policies: Sequence[frozenset[CPattern]],
    spacing: float,
    simulators: dict[str, Callable[[EvalEnvironment, str, int], TossOutcome]] | None = None,
    spec: WorkerSpec | None = None,
    n_jobs: int = 1,
    progress: bool = False,
    retry_failed: bool = False,
) -> tuple[list[tuple[str, EvalEnvironment, str, int]], list[TossOutcome], list[PolicyScore]]:
    """The Task Determinator's search: simulate each (environment, mode, seed) once, then
    score every policy pattern from those outcomes.

    :return: ``(tasks, outcomes, scores)``; ``len(tasks) == len(envs) * 2 * len(seeds)``
    """
    tasks = [(obj_name, env, mode, seed) for seed in seeds for env in envs for mode in MODES]
    outcomes = run_tasks(tasks, simulators, spec, n_jobs, progress, "evaluating")
    by_key = {
        (env.env_id, mode, seed): out
        for (_, env, mode, seed), out in zip(tasks, outcomes, strict=True)
    }
    env_outcomes = environment_outcomes(envs, seeds, by_key, spacing, retry_failed)
    scores = score_policy_patterns(env_outcomes, policies)
    return tasks, outcomes, scores
