"""
Do steep lobs land between boxes, and does the action grid hold them?

For every (slot, C-pattern) of the crowd playbook in the rows asked for, four pools of 32
actions aimed at the slot by their ballistic flight (landing within 2 cm of its distance
along the swing plane, arriving within 30 degrees of upright): drawn at random or the
steepest-descending (:func:`~sb3_toss.envs.ballistic.steep_lobs`), each from the env's action
grid and from ``--other``'s (by default the first grid, every range 30 degrees narrower at
each end, the same bins). Each pool goes through the playbook's successive halving in scenes of that C-pattern
(boxes beside the slot, half the further slots filled), and its winner is tossed in
``--held-out`` further scenes, the same for every pool. No model: what
the grid offers, chosen by tossing among boxes.

Printed per combination and per row: each pool's winner's held-out rate, and the
differences the env's grid minus the other (mean and standard error over the row's
combinations, paired). By default a toss counts only if it succeeded (the box rests in its slot and no box
already in the container moved out of its place) and the gripper touched no box in the
container on the way; ``--count clean`` drops the first condition to "in slot", ``--count
in-slot`` both (the fast toss's gripper is driven, so it shoves a box it meets; a real arm must
not meet it). Swings that would bring the arm into the container are refused before they
start (``sb3_toss.envs.keepout``), so the gripper should touch no box at all; both pools hold
only swings that check lets run with boxes in every other slot, as the playbook's lobs do. The halving chooses by the same count, and the
share of the winners' held-out tosses in which the gripper touched a box is printed too.

Usage::

    python benchmarks/steep_lobs.py --object O1 --rows 0 1 2 3 --held-out 48
"""

import argparse
import itertools
import json
import multiprocessing

import numpy as np

from sb3_toss.envs import playbook
from sb3_toss.envs.ballistic import aimed_pool, steep_lobs
from sb3_toss.envs.robot import plane_distance
from sb3_toss.envs.scene import ARM_BASE_XY
from sb3_toss.envs.toss import execute_toss, swing_is_clear
from sb3_toss.envs.toss_env import (
    ACTION_NVEC,
    ACTION_RANGES_DEG,
    FIRST_RANGES_DEG,
    TossEnv,
    action_to_angles,
    middle_grasp,
)
from sb3_toss.errors import UsageError
from sb3_toss.objects import get_object
from sb3_toss.patterns import ALL_CPATTERNS, parse_cpattern

POOL = 32
#: The halving: the longer last round, for a steadier choice than a training run can afford
ROUNDS = ((4, 8), (8, 3), (48, 1))
#: Seed bases of the halving's scenes and of the held-out scenes
SELECT, HELD_OUT = 1, 999
_ENV: dict[str, TossEnv] = {}
#: What each ``--count`` counts as landed
COUNTS = {
    "success": "succeeded, the gripper clear of the boxes",
    "clean": "in slot, the gripper clear of the boxes",
    "in-slot": "in slot, whatever the gripper touched",
}


def init(object_name: str) -> None:
    _ENV["env"] = TossEnv(**playbook.scene_kwargs({"object_name": object_name}, 2))


def score(job: tuple) -> tuple:
    """One combination: every pool's winner's held-out rate (in slot, the gripper clear),
    and the share of those tosses in which the gripper touched a box."""
    slot, name, seed, held_out, grids, count = job
    env = _ENV["env"]
    index = ALL_CPATTERNS.index(parse_cpattern(name))
    options = {"slot": slot, "cpattern": name}
    distance = plane_distance(env.world.grid.slot_center(*slot), ARM_BASE_XY)
    pool_seed = int(np.random.SeedSequence([seed, *slot, index]).generate_state(1)[0])
    outcomes: dict[tuple, bool] = {}

    sim, arm = env.world.sim, env.world.arm

    def toss(base: int, scene: int, grid: str, action: tuple[int, ...]) -> tuple[bool, bool]:
        """(landed as ``count`` asks, the gripper touched a box in the container) of one
        toss."""
        key = (base, scene, grid, action)
        if key not in outcomes:
            state = np.random.SeedSequence([seed, base, *slot, index, scene]).generate_state(1)
            env.reset(seed=int(state[0]), options=options)
            slot_, occupancy, grasp = env.task
            neighbours = env.world.reset(occupancy)
            boxes, touched = set(neighbours.values()), [False]

            def watch() -> None:
                if not touched[0]:
                    touched[0] = any(
                        b in boxes for a in arm.bodies for b, _ in sim.contact_bodies(a)
                    )

            angles = action_to_angles(np.asarray(action), ranges_deg=grids[grid])
            sim.on_step = watch
            try:
                out = execute_toss(env.world, slot_, grasp, *angles, neighbours)
            finally:
                sim.on_step = None
            outcomes[key] = (bool(out.success if count == "success" else out.in_slot), touched[0])
        return outcomes[key]

    def count_as(base: int, scene: int, grid: str, action: tuple[int, ...]) -> bool:
        """Landed with the gripper clear of every box (what a real arm may do), or with
        ``--count in-slot`` in slot whatever the gripper touched."""
        in_slot, touched = toss(base, scene, grid, action)
        return in_slot and (count == "in-slot" or not touched)

    rates, touches = {}, {}
    rng = np.random.default_rng(pool_seed)
    others = {(r, c) for r in range(env.world.grid.rows) for c in range(env.world.grid.cols)}
    others -= {tuple(slot)}
    grasp = middle_grasp(env.world.obj)
    for grid, ranges in grids.items():

        def clear(action: np.ndarray, ranges=ranges) -> bool:
            """What the playbook takes: swings the keep-out check lets run."""
            angles = action_to_angles(action, ranges_deg=ranges)
            return swing_is_clear(env.world, slot, grasp, *angles, others)

        aimed = rng.permutation(aimed_pool(distance, pool_seed, ranges_deg=ranges)[0])
        pools = {
            "random": np.array(list(itertools.islice(filter(clear, aimed), POOL))).reshape(-1, 6),
            "steep": steep_lobs(distance, POOL, pool_seed, clear=clear, ranges_deg=ranges),
        }
        for kind, pool in pools.items():
            order = list(dict.fromkeys(tuple(int(v) for v in a) for a in pool))
            if not order:  # a grid with no aimed, upright toss at this slot
                rates[f"{grid} {kind}"] = touches[f"{grid} {kind}"] = float("nan")
                continue
            landed: dict[tuple, list[bool]] = {a: [] for a in order}
            alive, scene = order, 0
            for n_scenes, keep in ROUNDS:
                for i in range(scene, scene + n_scenes):
                    for action in alive:
                        landed[action].append(count_as(SELECT, i, grid, action))
                scene += n_scenes
                alive = sorted(alive, key=lambda a: -np.mean(landed[a]))[:keep]
            winner = alive[0]
            held = [toss(HELD_OUT, j, grid, winner) for j in range(held_out)]
            rates[f"{grid} {kind}"] = float(
                np.mean([s and (count == "in-slot" or not t) for s, t in held])
            )
            touches[f"{grid} {kind}"] = float(np.mean([t for _, t in held]))
    return slot, name, rates, touches


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--object", default="O1")
    parser.add_argument("--rows", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--held-out", type=int, default=48, help="held-out scenes per winner")
    parser.add_argument(
        "--other",
        default=json.dumps(FIRST_RANGES_DEG),
        help="the grid to compare with, JSON [[lo, hi], ...] in degrees, one per factor",
    )
    parser.add_argument("--n-jobs", type=int, default=2, help="worker processes")
    parser.add_argument(
        "--count",
        choices=["success", "clean", "in-slot"],
        default="success",
        help="what counts as landed, in the halving and the held-out scenes: success with the "
        "gripper clear of every box, in slot with the gripper clear (clean), or in slot "
        "whatever it touched",
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        obj = get_object(args.object)
        if args.held_out < 1 or args.n_jobs < 1:
            raise UsageError(f"--held-out {args.held_out}, --n-jobs {args.n_jobs}: must be >= 1")
        if not set(args.rows) <= {0, 1, 2, 3}:
            raise UsageError(f"--rows {args.rows}: rows are 0 to 3")
        try:
            other = tuple((float(lo), float(hi)) for lo, hi in json.loads(args.other))
        except (ValueError, TypeError):
            raise UsageError(f"--other {args.other!r}: expected [[lo, hi], ...]") from None
        if len(other) != len(ACTION_NVEC) or any(hi <= lo for lo, hi in other):
            raise UsageError(f"--other {args.other!r}: six [lo, hi] with lo < hi")
    except UsageError as err:
        parser.exit(2, f"steep_lobs.py: {err}\n")
    grids = {"env": tuple(ACTION_RANGES_DEG), "other": other}
    jobs = [
        (slot, p.name, args.seed, args.held_out, grids, args.count)
        for slot, p in playbook.combinations()
        if slot[0] in args.rows
    ]
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(args.n_jobs, initializer=init, initargs=(obj.name,)) as pool:
        results = list(pool.imap(score, jobs))
    keys = list(results[0][2])
    print(
        f"{obj.name}: held-out rate of each pool's winner "
        f"({COUNTS[args.count]}; "
        f"{args.held_out} scenes; chosen by the same rate)"
    )
    print("slot    C-pattern  " + "  ".join(f"{k:>14}" for k in keys))
    for slot, name, rates, _ in results:
        print(f"{slot!s:7} {name:9}  " + "  ".join(f"{100 * rates[k]:13.0f}%" for k in keys))
    for row in args.rows:
        table = np.array([[r[k] for k in keys] for s, _, r, _ in results if s[0] == row])
        touch = np.array([[t[k] for k in keys] for s, _, _, t in results if s[0] == row])
        line = "  ".join(
            f"{k} {100 * m:.1f}%" for k, m in zip(keys, table.mean(axis=0), strict=True)
        )
        print(f"row {row} ({len(table)} combinations): {line}")
        line = "  ".join(
            f"{k} {100 * m:.0f}%" for k, m in zip(keys, touch.mean(axis=0), strict=True)
        )
        print(f"   the gripper touched a box: {line}")
        for kind in ("random", "steep"):
            diff = table[:, keys.index(f"env {kind}")] - table[:, keys.index(f"other {kind}")]
            error = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else 0.0
            print(f"   {kind}: env - other {100 * diff.mean():+.1f} +- {100 * error:.1f}")


if __name__ == "__main__":
    main()
