"""
What it costs that every toss is its own, and what it buys.

The simulator clears, at every reset, the state Bullet keeps between attempts (a moved
box's inertia and last pose), keeps the boxes in slots awake, and has the solver take
every island in one batch for all of its iterations (``docs/design.md``, section 1). This
benchmark sets up the simulator as it was before, in the same process: the solver's early
exit and batches back, boxes in slots asleep until hit, nothing forgotten. It then runs
both side by side:

- **history**: each of ``--tosses`` random actions (half in the open container, half in
  crowded scenes of pt-table's kind) tossed once in a new world and once more in a world
  that tossed other actions before it; the share whose end state (box and neighbours'
  poses) differs;
- **cost**: tosses per CPU second of the same actions, in the open container and among
  boxes, alternating the two set-ups block by block so that both see the same machine.

Usage::

    python benchmarks/history_cost.py --tosses 200 --seed 0
"""

import argparse
import time

import numpy as np

from sb3_toss.envs.arrangement import evaluation_set
from sb3_toss.envs.scene import World
from sb3_toss.envs.toss import execute_toss
from sb3_toss.envs.toss_env import ACTION_NVEC, action_to_angles
from sb3_toss.errors import UsageError
from sb3_toss.objects import get_object

SETUPS = ("today", "before")


def make_world(obj, setup: str) -> World:
    """A hand world as today's simulator builds it, or as the simulator before did."""
    world = World(obj, arm="hand")
    if setup == "before":
        sim = world.sim
        # PyBullet's defaults: stop once the residual is below 1e-7; batches of 128.
        sim.p.setPhysicsEngineParameter(solverResidualThreshold=1e-7, minimumSolverIslandSize=128)
        sim.forget_motion = lambda poses: None

        def put_in_slot(body: int, row: int, col: int) -> None:
            World.put_in_slot(world, body, row, col)  # then asleep until hit, as before
            sim.p.changeDynamics(body, -1, activationState=sim.p.ACTIVATION_STATE_SLEEP)

        world.put_in_slot = put_in_slot
    return world


def toss(world: World, obj, env, action: np.ndarray, crowded: bool) -> np.ndarray:
    """One toss; the end state: the box's pose and the poses of the boxes around it."""
    neighbours = world.reset(env.occupancy if crowded else None)
    execute_toss(world, env.slot, env.grasp_for(obj, 0), *action_to_angles(action), neighbours)
    bodies = [world.flyer, *neighbours.values()]
    return np.concatenate([np.concatenate(world.sim.pose(b)) for b in bodies])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].strip())
    parser.add_argument("--tosses", type=int, default=200, help="actions, half among boxes")
    parser.add_argument("--object", default="O1")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        if args.tosses < 2:
            raise UsageError(f"--tosses {args.tosses} must be at least 2")
        obj = get_object(args.object)
    except UsageError as err:
        parser.exit(2, f"history_cost.py: {err}\n")
    rng = np.random.default_rng(args.seed)
    envs = evaluation_set(obj, per_pattern=max(1, args.tosses // 24), seed=args.seed)
    cases = [
        (envs[int(rng.integers(len(envs)))], rng.integers(0, ACTION_NVEC), i % 2 == 0)
        for i in range(args.tosses)
    ]

    print(f"{args.object}, {args.tosses} random actions, half among boxes, seed {args.seed}")
    for setup in SETUPS:
        fresh = []
        for env, action, crowded in cases:
            world = make_world(obj, setup)
            fresh.append(toss(world, obj, env, action, crowded))
            world.close()
        world = make_world(obj, setup)
        again = [toss(world, obj, *case) for case in cases]
        world.close()
        differ = [not np.array_equal(a, b) for a, b in zip(fresh, again, strict=True)]
        crowd = [d for d, case in zip(differ, cases, strict=True) if case[2]]
        open_ = [d for d, case in zip(differ, cases, strict=True) if not case[2]]
        print(
            f"  {setup:6s}: after other tosses, the end state differs from a new world's in "
            f"{np.mean(crowd):.1%} of the tosses among boxes, {np.mean(open_):.1%} in the open"
        )

    spent = {(s, c): 0.0 for s in SETUPS for c in (False, True)}
    counts = {c: sum(case[2] == c for case in cases) for c in (False, True)}
    worlds = {s: make_world(obj, s) for s in SETUPS}
    blocks = np.array_split(np.arange(len(cases)), 4)
    for block in blocks:
        for setup in SETUPS:
            for i in block:
                env, action, crowded = cases[i]
                began = time.process_time()
                toss(worlds[setup], obj, env, action, crowded)
                spent[(setup, crowded)] += time.process_time() - began
    for world in worlds.values():
        world.close()
    for crowded, where in ((False, "open container"), (True, "among boxes")):
        rate = {s: counts[crowded] / spent[(s, crowded)] for s in SETUPS}
        print(
            f"  {where:14s}: {rate['today']:.0f} tosses/s today, {rate['before']:.0f} before "
            f"(today / before = {rate['today'] / rate['before']:.2f})"
        )


if __name__ == "__main__":
    main()
