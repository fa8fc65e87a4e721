"""The crowd playbook: one toss per slot and number of boxes beside it, chosen among boxes.

For every slot of the grid and every number of movable neighbours its walls allow (1 to 4;
with ``diagonal``, also none: the slot's only neighbouring boxes stand in its diagonal
cells), the model's own deterministic tosses there (with a trained ranker, its choices
among the critic's best) and as many steep lobs onto the slot are the candidates;
successive halving tosses each in scenes of that C-pattern (the boxes beside the slot on
random sides, half the further slots filled, a fresh grasp per toss) and keeps the
candidates that succeeded most often (in the slot, the other boxes in place), until one is
left. With ``model_candidate`` the model itself, tossing its own choice for each grasp, is
one more candidate; where it is kept, the entry stays empty and the model goes on choosing
there. An entry acts for the model wherever that many boxes stand beside that slot, whatever
the grasp (``BranchingQNetwork``'s ``crowd={"playbook": ..., "diagonal": ...}``).
Every combination has its own seed, so the result does not depend on the worker count.
"""

from __future__ import annotations

import functools
import multiprocessing
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from sb3_toss.errors import UsageError
from sb3_toss.patterns import ALL_CPATTERNS, CPattern, parse_cpattern, side_kinds

from .scene import COLS, ROWS
from .toss_env import ACTION_NVEC

#: Successive halving: (new scenes every surviving candidate is tossed in, candidates kept).
#: Two scenes in the first round pay for the steep lobs among the candidates: on O1's model
#: they chose as well as four (``benchmarks/crowd_playbook.py --rounds``)
ROUNDS = ((2, 8), (8, 3), (16, 1))
#: A longer last round: a better choice (``benchmarks/playbook_rounds.py``) at about 6,000
#: more tosses, more than a training run's 15 minutes leave room for (``playbook_rounds``)
LONG_ROUNDS = ((4, 8), (8, 3), (48, 1))
#: Deterministic tosses of the model that make the candidates (distinct ones are kept); a
#: run's playbook adds as many steep lobs (``TrainConfig.playbook_lobs``)
CANDIDATES = 32
#: Crowd-stage tosses from which a run builds the full playbook (the protocol's 200 crowd
#: episodes of 30); a shorter crowd stage builds a proportionally smaller one
FULL_AT = 6000
#: Share of the slots beyond the target's sides that hold a box, as in pt-table's scenes
FILL = 0.5
#: Most boxes beside a slot: the playbook has one entry per slot for 1 to this many
MOST_BESIDE = 4
#: The open container's halving (:func:`build_open_book`): more tosses per slot than among
#: boxes, since there are 20 combinations rather than 82 (``LONG_ROUNDS`` chose tosses that
#: landed 1-3 points more often than the model's own on an O2 model, ``ROUNDS`` none)
OPEN_ROUNDS = LONG_ROUNDS
#: Main-stage tosses from which a run builds the full open book (the protocol's 1000 main
#: episodes of 30); a shorter main stage builds a proportionally smaller one
OPEN_FULL_AT = 30000
#: Columns of the playbook log, one row per candidate and combination
LOG_COLUMNS = ("row", "col", "cpattern", "action", "tosses", "landed", "chosen")
#: The log's ``action`` of the model's own choice (``model_candidate``)
MODEL = "model"


def combinations(
    rows: int = ROWS, cols: int = COLS, diagonal: bool = False
) -> list[tuple[tuple[int, int], CPattern]]:
    """Every (slot, C-pattern) with at least one movable neighbour, in grid order; with
    ``diagonal`` also each slot's pattern with none (its walls alone)."""
    empty = np.zeros((rows, cols), dtype=bool)
    out = []
    for r in range(rows):
        for c in range(cols):
            walls = side_kinds(empty, r, c).count("wall")
            out += [
                ((r, c), p)
                for p in ALL_CPATTERNS
                if p.n_walls == walls and (p.n_movable or diagonal)
            ]
    return out


def scaled(
    tosses: int, rounds: Sequence[tuple[int, int]] = ROUNDS, full_at: int = FULL_AT
) -> tuple[int, tuple[tuple[int, int], ...]]:
    """(candidates, rounds) for a run whose stage tossed ``tosses`` times: the full
    :data:`CANDIDATES` and ``rounds`` from ``full_at`` on (:data:`FULL_AT` for the crowd
    stage, :data:`OPEN_FULL_AT` for the main stage), else each scaled by the share (at least
    two candidates and one scene a round), so that a short run builds a short book."""
    share = min(1.0, max(0, tosses) / full_at)
    rounds = tuple((max(1, round(n * share)), keep) for n, keep in rounds)
    return max(2, round(CANDIDATES * share)), rounds


def most_tosses(
    crowd_tosses: int,
    rounds: Sequence[tuple[int, int]] = ROUNDS,
    lobs: bool = True,
    diagonal: bool = True,
    model_candidate: bool = True,
) -> int:
    """The most tosses the playbook built after ``crowd_tosses`` crowd tosses can make (the
    time budget's estimate): every combination's candidates distinct, the model's as many
    lobs with ``lobs``, the model itself with ``model_candidate``, through the halving of
    ``rounds`` scaled as :func:`scaled` does."""
    n_candidates, rounds = scaled(crowd_tosses, rounds)
    alive = n_candidates * (2 if lobs else 1) + int(model_candidate)
    per_combination = 0
    for n_scenes, keep in rounds:
        per_combination += alive * n_scenes
        alive = min(alive, keep)
    return per_combination * _n_combinations(diagonal)


@functools.cache  # the time budget asks at every crowd step
def _n_combinations(diagonal: bool) -> int:
    return len(combinations(diagonal=diagonal))


def check_rounds(rounds: Sequence[tuple[int, int]]) -> None:
    """Refuse rounds that toss nothing or keep no candidate."""
    if not rounds or any(n < 1 or keep < 1 for n, keep in rounds) or rounds[-1][1] != 1:
        raise UsageError(f"playbook rounds {list(rounds)}: positive sizes ending in 1 kept")


def scene_kwargs(env_kwargs: dict[str, Any], episode_length: int) -> dict[str, Any]:
    """``TossEnv`` arguments of the playbook's scenes for a box and arm's ``env_kwargs``:
    boxes beside the slot, :data:`FILL` of the further slots filled, all of them seen."""
    return {
        **env_kwargs,
        "fill": FILL,
        "neighbours": True,
        "observe_neighbours": True,
        "episode_length": episode_length,
    }


_WORKER: dict[str, Any] = {}


def init_worker(model_path: str, env_kwargs: dict[str, Any], ranked: bool = True) -> None:
    """Load a worker process's model (its playbook set aside) and ``TossEnv``; ``ranked``:
    see :func:`model_candidates`."""
    import torch as th

    from sb3_toss.models import load_toss_model

    from .toss_env import TossEnv, observes_neighbours

    # One thread per worker: the workers share the cores, and the critic's values (hence
    # the candidates) come out the same in one process as in several.
    _WORKER["threads"] = th.get_num_threads()
    th.set_num_threads(1)
    model = load_toss_model(model_path)
    for net in (model.q_net, model.q_net_target):
        for name in ("playbook", "open_book"):  # the candidates are the model's own choices
            if getattr(net, name, None) is not None:
                getattr(net, name).fill_(-1)
    _WORKER["model"] = model
    # The scenes show the model what it observes: the eight cells only to a model that reads them.
    _WORKER["env"] = TossEnv(**{**env_kwargs, "observe_neighbours": observes_neighbours(model)})
    _WORKER["ranked"] = ranked


def _close() -> None:
    import torch as th

    if "env" in _WORKER:
        _WORKER.pop("env").close()
    if "threads" in _WORKER:
        th.set_num_threads(_WORKER["threads"])
    _WORKER.clear()


def model_candidates(
    slot: tuple[int, int], name: str, seed: int, n_candidates: int
) -> list[tuple[int, ...]]:
    """A worker's model's distinct deterministic tosses at ``slot`` in ``n_candidates``
    scenes of C-pattern ``name``, in the order first tossed; the scenes follow from
    (``seed``, slot, pattern) alone, and the worker's env goes on from them. Unless the
    worker is ``ranked`` (:func:`init_worker`), they are the critic's own choices, its crowd
    ranker set aside (``TrainConfig.playbook_ranked``)."""
    model, env = _WORKER["model"], _WORKER["env"]
    index = ALL_CPATTERNS.index(parse_cpattern(name))
    env.reset(seed=int(np.random.SeedSequence([seed, *slot, index]).generate_state(1)[0]))
    options = {"slot": slot, "cpattern": name}
    seen: dict[tuple[int, ...], None] = {}
    # Unranked: the ranker set aside while the candidates are drawn, and put back after, since
    # the model's own choice (``model_candidate``) competes as the model acts.
    nets = [] if _WORKER.get("ranked", True) else [model.q_net, model.q_net_target]
    nets = [net for net in nets if hasattr(net, "crowd_ready")]
    ready = [bool(net.crowd_ready) for net in nets]
    for net in nets:
        net.crowd_ready.fill_(False)
    try:
        for _ in range(n_candidates):
            obs, _ = env.reset(options=options)
            action, _ = model.predict(obs, deterministic=True)
            seen.setdefault(tuple(int(v) for v in action), None)
    finally:
        for net, was in zip(nets, ready, strict=True):
            net.crowd_ready.fill_(was)
    return list(seen)


def playbook_candidates(
    slot: tuple[int, int], name: str, seed: int, n_candidates: int, n_lobs: int = 0
) -> list[tuple[int, ...]]:
    """A combination's candidates: the worker's model's own (:func:`model_candidates`), then
    up to ``n_lobs`` steep lobs onto the slot (:func:`~sb3_toss.envs.ballistic.steep_lobs`,
    the same for every pattern of the slot) that the model did not choose itself. The model
    learns its tosses in the open container, where a flat toss lands as well as a steep one;
    between boxes a box that arrives steeply slides less into them. Only lobs whose swing
    the keep-out check lets run with boxes in every other slot, for the middle grasp, are
    taken: many of the steepest bring the arm down into the container."""
    own = model_candidates(slot, name, seed, n_candidates)
    if n_lobs < 1:
        return own
    from .ballistic import steep_lobs
    from .robot import plane_distance
    from .scene import ARM_BASE_XY
    from .toss import swing_is_clear
    from .toss_env import action_to_angles, middle_grasp

    key = (tuple(slot), seed, n_lobs)
    cache = _WORKER.setdefault("lobs", {})
    if key not in cache:  # the same for every pattern of the slot
        world = worker_env().world
        grid = world.grid
        distance = plane_distance(grid.slot_center(*slot), ARM_BASE_XY)
        lob_seed = int(np.random.SeedSequence([seed, *slot]).generate_state(1)[0])
        others = {(r, c) for r in range(grid.rows) for c in range(grid.cols)} - {tuple(slot)}
        grasp = middle_grasp(world.obj)

        def clear(action: np.ndarray) -> bool:
            return swing_is_clear(world, slot, grasp, *action_to_angles(action), others)

        lobs = steep_lobs(distance, n_lobs, lob_seed, clear=clear)
        cache[key] = [tuple(int(v) for v in a) for a in lobs]
    return list(dict.fromkeys([*own, *cache[key]]))


def worker_env():
    """The ``TossEnv`` of this worker process (:func:`init_worker`)."""
    return _WORKER["env"]


def choose(job: tuple[tuple[int, int], str, int, tuple, int, int, bool]) -> tuple[Any, ...]:
    """One combination's halving, for a job (slot, pattern name, seed, rounds, candidates,
    steep lobs, model candidate): (slot, pattern name, log rows, chosen 0-based bins, all -1
    where the model itself was kept)."""
    slot, name, seed, rounds, n_candidates, n_lobs, with_model = job
    model, env = _WORKER["model"], _WORKER["env"]
    start = np.asarray(model.q_net.action_start)
    options = {"slot": slot, "cpattern": name}
    # The model first: on a tie it is kept, and the book changes nothing there.
    candidates: dict[tuple[int, ...] | str, list[bool]] = {MODEL: []} if with_model else {}
    candidates |= {a: [] for a in playbook_candidates(slot, name, seed, n_candidates, n_lobs)}
    alive = list(candidates)
    for n_scenes, keep in rounds:
        for _ in range(n_scenes):
            obs, _ = env.reset(options=options)
            for action in alive:  # the same boxes for every candidate, a new grasp each
                if action == MODEL:
                    toss = model.predict(obs, deterministic=True)[0]
                else:
                    toss = np.asarray(action)
                obs, _, _, _, info = env.step(toss)
                candidates[action].append(bool(info["success"]))
        # Stable: ties keep the model's own order (its first greedy toss first).
        alive = sorted(alive, key=lambda a: -np.mean(candidates[a]))[:keep]
    chosen = alive[0]
    log = [
        (*slot, name, a if a == MODEL else " ".join(map(str, a)), len(v), int(sum(v)), a == chosen)
        for a, v in candidates.items()
    ]
    bins = np.full(len(start), -1) if chosen == MODEL else np.asarray(chosen) - start
    return slot, name, log, bins


def _halvings(
    model_path: str,
    kwargs: dict[str, Any],
    ranked: bool,
    n_jobs: int,
    jobs: list[tuple],
    take: Callable[[Any], None],
) -> None:
    """Run :func:`choose` on every job in this process or in ``n_jobs`` workers, handing
    ``take`` the results in the jobs' order."""
    if n_jobs == 1:
        init_worker(model_path, kwargs, ranked)
        try:
            take(choose(job) for job in jobs)
        finally:
            _close()
    else:
        ctx = multiprocessing.get_context("spawn")
        with ctx.Pool(
            n_jobs, initializer=init_worker, initargs=(model_path, kwargs, ranked)
        ) as pool:
            take(pool.imap(choose, jobs))


def build_playbook(
    model_path: str,
    env_kwargs: dict[str, Any],
    seed: int,
    n_jobs: int = 1,
    rounds: Sequence[tuple[int, int]] = ROUNDS,
    candidates: int = CANDIDATES,
    on_done: Callable[[int, int], None] | None = None,
    lobs: int = 0,
    diagonal: bool = False,
    model_candidate: bool = False,
    ranked: bool = True,
) -> tuple[np.ndarray, list[tuple]]:
    """The playbook of a saved model: (rows * cols, :data:`MOST_BESIDE` (+ 1 with
    ``diagonal``, first), n_branches) 0-based bins, -1 where a slot allows fewer boxes beside
    it or the model itself was kept, and the log (:data:`LOG_COLUMNS`).

    :param model_path: the model ``.zip`` (its deterministic tosses are the candidates)
    :param env_kwargs: ``TossEnv`` arguments of the model's box and arm (``fill`` and the
        neighbourhood are set here)
    :param seed: base seed; each combination's scenes and grasps follow from it alone
    :param n_jobs: worker processes
    :param rounds: see :data:`ROUNDS`
    :param candidates: deterministic tosses that make the candidates (:data:`CANDIDATES`)
    :param on_done: called with (combinations done, all) after each
    :param lobs: steep lobs added to each combination's candidates (:func:`playbook_candidates`)
    :param diagonal: also an entry for each slot with no box beside it (:func:`combinations`),
        for scenes whose only neighbouring boxes stand in its diagonal cells
    :param model_candidate: the model's own choice competes in every halving
    :param ranked: the candidates are the model's deterministic tosses with its crowd ranker
        choosing among the critic's best (as the playbooks of runs before
        ``TrainConfig.playbook_ranked`` were built), else the critic's alone
        (:func:`model_candidates`)
    """
    check_rounds(rounds)
    if candidates < 1:
        raise UsageError(f"playbook candidates={candidates}: must be at least 1")
    if lobs < 0:
        raise UsageError(f"playbook lobs={lobs}: must be 0 or more")
    # Long enough for every candidate of a round in one scene, the model's own choice too.
    kwargs = scene_kwargs(env_kwargs, episode_length=candidates + lobs + 2)
    jobs = [
        (slot, p.name, seed, tuple(rounds), candidates, lobs, model_candidate)
        for slot, p in combinations(diagonal=diagonal)
    ]
    depth = MOST_BESIDE + int(diagonal)
    book = np.full((ROWS * COLS, depth, len(ACTION_NVEC)), -1, dtype=np.int64)
    log: list[tuple] = []

    def take(results) -> None:
        for done, (slot, name, rows, bins) in enumerate(results, start=1):
            level = parse_cpattern(name).n_movable - 1 + int(diagonal)
            book[slot[0] * COLS + slot[1], level] = bins
            log.extend(rows)
            if on_done is not None:
                on_done(done, len(jobs))

    _halvings(model_path, kwargs, ranked, n_jobs, jobs, take)
    return book, log


def open_scene_kwargs(env_kwargs: dict[str, Any], episode_length: int) -> dict[str, Any]:
    """``TossEnv`` arguments of the open container's scenes: no box but the tossed one (the
    eight cells, where the model observes them, all empty)."""
    return {**env_kwargs, "fill": 0.0, "neighbours": False, "episode_length": episode_length}


def build_open_book(
    model_path: str,
    env_kwargs: dict[str, Any],
    seed: int,
    n_jobs: int = 1,
    rounds: Sequence[tuple[int, int]] = OPEN_ROUNDS,
    candidates: int = CANDIDATES,
    on_done: Callable[[int, int], None] | None = None,
    ranked: bool = True,
) -> tuple[np.ndarray, list[tuple]]:
    """The open container's entries of a saved model: for each slot with no box in the
    container, the toss among the model's own (and the model itself, choosing for each
    grasp) that landed most often by successive halving. (rows * cols, n_branches) 0-based
    bins, -1 where the model itself was kept, and the log (:data:`LOG_COLUMNS`).

    Arguments as :func:`build_playbook`'s; the slot's C-pattern is its walls alone."""
    from sb3_toss.patterns import classify_slot

    check_rounds(rounds)
    if candidates < 1:
        raise UsageError(f"open book candidates={candidates}: must be at least 1")
    kwargs = open_scene_kwargs(env_kwargs, episode_length=candidates + 2)
    empty = np.zeros((ROWS, COLS), dtype=bool)
    jobs = [
        ((r, c), classify_slot(empty, r, c).name, seed, tuple(rounds), candidates, 0, True)
        for r in range(ROWS)
        for c in range(COLS)
    ]
    book = np.full((ROWS * COLS, len(ACTION_NVEC)), -1, dtype=np.int64)
    log: list[tuple] = []

    def take(results) -> None:
        for done, (slot, _, rows, bins) in enumerate(results, start=1):
            book[slot[0] * COLS + slot[1]] = bins
            log.extend(rows)
            if on_done is not None:
                on_done(done, len(jobs))

    _halvings(model_path, kwargs, ranked, n_jobs, jobs, take)
    return book, log
