"""
Tosses per second of ``sb3_toss/Toss-v0`` with random actions: the fast toss (``arm="hand"``,
the default) beside the full-arm toss (``arm="full"``) and the bare-physics floor.

Both settings toss the same random actions from the same seed. The goals: at least 200 tosses
per CPU second for the fast toss, and at least three times the full-arm rate of the same run.

The env run counts the physics steps a toss takes (swing to the release angles plus flight
and settling: ``ceil(info["swing_time"] / dt) + info["flight_time"] / dt``). The floor is the
same box (same size and mass, the same kind of body as the one in the hand) alone in a world
of a floor and one shelf box: dropped from the height that lands it at the env's mean release
speed, tumbling, and stepped exactly as many steps as an average toss. ``Sim`` offers no
velocity setter, so the box is given its speed by a drop instead of a throw; the cost of a
step depends on the contacts, not on the direction of flight. The ratio says how much of a
toss is physics and how much is everything around it (motor commands, contact queries, the
reset, the reward).

Runs in one process on one core (``--pin`` pins it). Rates are per CPU second of this process
(``time.process_time``), so other load on a shared machine does not distort them; the
wall-clock rate is printed beside.

Usage::

    python benchmarks/env_throughput.py --tosses 300 --object O1 --seed 0 [--cell-hits]

``--cell-hits`` also times the fast toss with ``Toss-v0(cell_hits=True)``, which measures the
box's path against boxes in the eight cells around the slot for the touch head.
"""

import argparse
import math
import os
import statistics
import time

import gymnasium as gym
import numpy as np

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.envs.scene import SHELF_HEIGHT
from sb3_toss.envs.sim import Sim
from sb3_toss.objects import get_object

GOAL_TOSSES_PER_S = 200.0
GOAL_SPEEDUP = 3.0


def pin_to_one_core() -> str:
    if hasattr(os, "sched_setaffinity"):
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return f"pinned to core {core}"
    return "not pinned (no sched_setaffinity)"


def env_run(
    object_name: str, tosses: int, warmup: int, seed: int, arm: str = "hand", **kwargs
) -> dict[str, float]:
    """Time ``tosses`` random tosses after ``warmup`` untimed ones (``kwargs``: more of
    ``Toss-v0``'s arguments)."""
    env = gym.make("sb3_toss/Toss-v0", object_name=object_name, arm=arm, **kwargs)
    try:
        dt = env.unwrapped.world.sim.timestep
        env.reset(seed=seed)
        env.action_space.seed(seed)
        for _ in range(warmup):
            *_, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        steps, speeds, released = [], [], 0
        elapsed = wall = 0.0
        for _ in range(tosses):
            action = env.action_space.sample()
            t0, w0 = time.process_time(), time.perf_counter()
            _, _, term, trunc, info = env.step(action)
            if term or trunc:
                env.reset()
            elapsed += time.process_time() - t0
            wall += time.perf_counter() - w0
            steps.append(
                math.ceil(info["swing_time"] / dt - 1e-9) + round(info["flight_time"] / dt)
            )
            speeds.append(info["release_speed"])
            released += bool(info["released"])
    finally:
        env.close()
    return {
        "seconds": elapsed,
        "wall": wall,
        "tosses_per_s": tosses / elapsed,
        "steps_per_toss": statistics.fmean(steps),
        "steps_per_s": sum(steps) / elapsed,
        "release_speed": statistics.fmean(speeds),
        "released": released / tosses,
        "dt": dt,
    }


def floor_run(object_name: str, tosses: int, steps_per_toss: float, speed: float, seed: int):
    """The same box flying and landing alone, ``steps_per_toss`` steps per 'toss'."""
    obj = get_object(object_name)
    sim = Sim()
    try:
        sim.create_box((3.0, 3.0, 0.01), (0.0, 0.0, -0.01), friction=0.6)
        sim.create_box((0.5, 0.5, SHELF_HEIGHT / 2), (0.5, 0.0, SHELF_HEIGHT / 2), friction=0.5)
        # As the box in the hand: a multibody with the CCD settings of the pool boxes.
        box = sim.create_box(
            obj.half_extents, (0.5, 0.0, 1.0), mass=obj.mass, ccd=True, maximal=False
        )
        drop = speed**2 / (2 * 9.81)  # lands at the env's mean release speed
        rng = np.random.default_rng(seed)
        n = max(1, round(steps_per_toss))
        start = SHELF_HEIGHT + max(obj.half_extents) * 1.8 + drop
        elapsed = wall = 0.0
        for _ in range(tosses):
            tilt = sim.quaternion(rng.uniform(-0.6, 0.6, size=3))
            t0, w0 = time.process_time(), time.perf_counter()
            sim.set_pose(box, (0.5 + rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), start), tilt)
            sim.step(n)
            elapsed += time.process_time() - t0
            wall += time.perf_counter() - w0
            assert sim.pose(box)[0][2] > SHELF_HEIGHT  # it landed on the shelf
    finally:
        sim.close()
    return {
        "seconds": elapsed,
        "wall": wall,
        "tosses_per_s": tosses / elapsed,
        "steps_per_toss": float(n),
        "steps_per_s": tosses * n / elapsed,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=300, help="timed tosses (default 300)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed tosses first (default 20)")
    parser.add_argument("--object", default="O1", help="O1-O3 or U1-U3 (default O1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pin", action="store_true", help="pin the process to one core")
    parser.add_argument(
        "--cell-hits",
        action="store_true",
        help="also time the fast toss with Toss-v0(cell_hits=True) (the touch head's labels)",
    )
    args = parser.parse_args()
    if args.tosses < 1:
        parser.error(f"--tosses {args.tosses}: must be at least 1")
    try:
        get_object(args.object)  # a bad name fails here, before anything runs
    except ValueError as exc:
        parser.error(str(exc))

    pinned = pin_to_one_core() if args.pin else "one process, one thread"
    env = env_run(args.object, args.tosses, args.warmup, args.seed, arm="hand")
    full = env_run(args.object, args.tosses, args.warmup, args.seed, arm="full")
    floor = floor_run(
        args.object, args.tosses, env["steps_per_toss"], env["release_speed"], args.seed
    )

    print(
        f"Toss-v0 throughput, object {args.object}, {args.tosses} tosses, seed {args.seed}, {pinned}"
    )
    print(
        f"physics step {env['dt'] * 1000:.3f} ms; {env['steps_per_toss']:.1f} steps per toss; "
        f"mean release speed {env['release_speed']:.2f} m/s; released {env['released']:.0%}"
    )
    print()
    print(
        f"{'run':<22} {'tosses/s':>9} {'steps/s':>9} {'us/step':>8} {'CPU s':>7} "
        f"{'wall s':>7} {'wall tosses/s':>13}"
    )
    rows = [("Toss-v0 arm=hand", env), ("Toss-v0 arm=full", full), ("bare box (floor)", floor)]
    if args.cell_hits:
        hits = env_run(args.object, args.tosses, args.warmup, args.seed, cell_hits=True)
        rows.insert(1, ("hand, cell_hits=True", hits))
    for name, r in rows:
        print(
            f"{name:<22} {r['tosses_per_s']:9.1f} {r['steps_per_s']:9.0f} "
            f"{1e6 / r['steps_per_s']:8.1f} {r['seconds']:7.2f} {r['wall']:7.2f} "
            f"{args.tosses / r['wall']:13.1f}"
        )
    print()
    ratio = env["tosses_per_s"] / floor["tosses_per_s"]
    speedup = env["tosses_per_s"] / full["tosses_per_s"]
    print(
        f"ratio hand / floor: {ratio:.3f} (the fast toss runs at {ratio:.1%} of the bare-physics rate)"
    )
    print(f"speed-up hand / full: {speedup:.2f}x")
    if args.cell_hits:
        extra = 1e3 * (1 / hits["tosses_per_s"] - 1 / env["tosses_per_s"])
        print(
            f"cell_hits: {extra:.2f} ms more per toss, "
            f"{env['tosses_per_s'] / hits['tosses_per_s'] - 1:.1%} more time"
        )
    verdict = "meets" if env["tosses_per_s"] >= GOAL_TOSSES_PER_S else "misses"
    print(f"goal >= {GOAL_TOSSES_PER_S:.0f} tosses/s (CPU): {verdict} ({env['tosses_per_s']:.1f})")
    verdict = "meets" if speedup >= GOAL_SPEEDUP else "misses"
    print(f"goal >= {GOAL_SPEEDUP:.0f}x the full arm: {verdict} ({speedup:.2f}x)")


if __name__ == "__main__":
    main()
