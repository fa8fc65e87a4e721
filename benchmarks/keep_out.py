"""
What the keep-out check refuses, and what a swing it refuses would have done.

Random tosses of O1, on the env's action grid and on the first one (30 degrees narrower at
each end), in ``Toss-v0``'s scenes (a C-pattern's boxes beside the slot) and in the crowd
playbook's (those, and half the further slots filled), with the fast toss's hand
and with the full arm. Each set is run twice in the same process: as the simulator tosses
(swings that would meet the container refused before they start,
:func:`sb3_toss.envs.keepout.path_is_clear`) and with the check switched off, the baseline.
Printed per set: refused swings, tosses in which the robot touched the shelf, a wall or a
box in the container (watched after every physics step), boxes left more than 5 mm inside
the shelf, and successes.

Usage::

    python benchmarks/keep_out.py --tosses 300
"""

import argparse

import numpy as np

from sb3_toss.envs import playbook
from sb3_toss.envs import toss as toss_module
from sb3_toss.envs.scene import SHELF_HEIGHT
from sb3_toss.envs.toss import PATH_BLOCKED, lowest_point, watched_toss
from sb3_toss.envs.toss_env import (
    ACTION_NVEC,
    ACTION_RANGES_DEG,
    FIRST_RANGES_DEG,
    TossEnv,
    action_to_angles,
)
from sb3_toss.errors import UsageError

#: A box whose lowest point ends this far inside the shelf was pressed into it
SUNK = 0.005


def run(grid: tuple, crowd: bool, arm: str, tosses: int, seed: int) -> dict[str, int]:
    """Counts over ``tosses`` random tosses (the same scenes and actions for every call)."""
    kwargs = {"object_name": "O1", "arm": arm}
    env = TossEnv(**(playbook.scene_kwargs(kwargs, 2) if crowd else kwargs))
    world, sim = env.world, env.world.sim
    rng = np.random.default_rng(seed)
    counts = dict.fromkeys(("refused", "touched", "sunk", "success"), 0)
    try:
        for i in range(tosses):
            env.reset(seed=seed * 100_000 + i)
            slot, occupancy, grasp = env.task
            neighbours = world.reset(occupancy)
            action = rng.integers(0, ACTION_NVEC)
            angles = action_to_angles(action, grid)
            out, touched = watched_toss(world, slot, grasp, *angles, neighbours)
            counts["refused"] += out.failure == PATH_BLOCKED
            counts["touched"] += touched
            counts["success"] += out.success
            for body in neighbours.values():
                low = lowest_point(sim, world.obj, *sim.pose(body))
                counts["sunk"] += bool(low < SHELF_HEIGHT - SUNK)
    finally:
        env.close()
    return counts


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=300, help="tosses per set")
    parser.add_argument("--arms", nargs="+", default=["hand", "full"], choices=["hand", "full"])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        if args.tosses < 1:
            raise UsageError(f"--tosses {args.tosses}: must be >= 1")
    except UsageError as err:
        parser.exit(2, f"keep_out.py: {err}\n")
    checked = toss_module.path_is_clear
    print(f"O1, {args.tosses} random tosses per set: refused / robot touched the container /")
    print("boxes pressed into the shelf / successes, with the keep-out check and without it")
    for name, grid in (("first grid", FIRST_RANGES_DEG), ("env grid", tuple(ACTION_RANGES_DEG))):
        for crowd in (False, True):
            for arm in args.arms:
                line = []
                for check in (True, False):
                    toss_module.path_is_clear = checked if check else (lambda *a, **k: True)
                    try:
                        c = run(grid, crowd, arm, args.tosses, args.seed)
                    finally:
                        toss_module.path_is_clear = checked
                    line.append(f"{c['refused']} / {c['touched']} / {c['sunk']} / {c['success']}")
                scene = "half filled" if crowd else "Toss-v0's"
                print(f"{name:10}  {scene:11}  {arm:4}  with: {line[0]:17}  without: {line[1]}")


if __name__ == "__main__":
    main()
