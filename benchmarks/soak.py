"""
Soak test of the simulator: random tosses over every object, C-pattern and a spread of
supported custom sizes. Counts crashes, non-finite numbers (observation, reward, info) and
released boxes that end inside the floor, the shelf, the pedestal or a wall.

A box "ends inside" a body when, at the end of the toss, it is at rest (slower than
``--rest`` m/s) and their closest points overlap by more than ``--depth`` (5 mm: more than
the solver's resting slop). A toss whose outcome was decided with the box still moving (it
fell below the shelf top: off the shelf) ends mid-flight, possibly in the very step of an
impact; those overlaps are counted apart, as ``in_flight_overlap``.

Usage::

    python benchmarks/soak.py --tosses 10000
"""

import argparse
import itertools
import json
import math
import time
from collections import Counter

import numpy as np
import pybullet as pb
import torch as th

from sb3_toss.envs.toss_env import TossEnv
from sb3_toss.objects import OBJECT_NAMES, SIZE_LIMITS_MM
from sb3_toss.patterns import ALL_CPATTERNS


def sizes() -> list[tuple[str, dict]]:
    """The six catalogue boxes, the eight corners of the supported sizes and their middle."""
    out = [(name, {"object_name": name}) for name in OBJECT_NAMES]
    limits = [SIZE_LIMITS_MM[s] for s in ("width", "depth", "height")]
    for corner in itertools.product(*limits):
        out.append(("x".join(f"{v:g}" for v in corner), {"size_mm": corner}))
    middle = tuple((lo + hi) / 2 for lo, hi in limits)
    out.append(("x".join(f"{v:g}" for v in middle), {"size_mm": middle}))
    return out


def finite(value) -> bool:
    if isinstance(value, bool | str) or value is None:
        return True
    if isinstance(value, tuple | list | np.ndarray):
        return all(finite(v) for v in np.ravel(np.asarray(value, dtype=object)))
    if isinstance(value, int | float | np.floating | np.integer):
        return math.isfinite(float(value))
    return True


def overlap(env: TossEnv, depth: float) -> list[tuple[str, float]]:
    """Bodies the released box ends inside (by more than ``depth``), with the overlap (m)."""
    world = env.world
    bodies = {"floor": world.floor, "shelf": world.shelf, "pedestal": world.pedestal}
    bodies |= {f"wall{side}": body for side, body in world.walls.items()}
    inside = []
    for name, body in bodies.items():
        points = pb.getClosestPoints(
            world.flyer, body, distance=0.0, physicsClientId=world.sim.client
        )
        if points and min(p[8] for p in points) < -depth:
            inside.append((name, -min(p[8] for p in points)))
    return inside


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=10000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--depth", type=float, default=0.005, help="overlap counted (m)")
    parser.add_argument("--rest", type=float, default=0.05, help="speed at rest (m/s)")
    args = parser.parse_args()
    if args.tosses < 1 or args.depth <= 0:
        parser.error("--tosses must be at least 1 and --depth positive")
    th.set_num_threads(1)
    boxes = sizes()
    counts: Counter = Counter()
    examples: dict[str, list | str] = {}
    t0 = time.perf_counter()
    per_box = math.ceil(args.tosses / len(boxes))
    done = 0
    for b, (label, kwargs) in enumerate(boxes):
        env = TossEnv(**kwargs)
        env.reset(seed=args.seed + b)
        env.action_space.seed(args.seed + b)
        for i in range(min(per_box, args.tosses - done)):
            pattern = ALL_CPATTERNS[i % len(ALL_CPATTERNS)].name
            try:
                obs, _ = env.reset(options={"cpattern": pattern})
                counts["reset obs not finite"] += not finite(obs)
                action = env.action_space.sample()
                obs, reward, _, _, info = env.step(action)
            except Exception as exc:  # noqa: BLE001 - counting crashes is the point
                counts["crash"] += 1
                examples.setdefault("crash", f"{label} {pattern}: {exc!r}")
                continue
            done += 1
            bad = [k for k, v in info.items() if not finite(v)]
            if not finite(obs) or not finite(reward) or bad:
                counts["not finite"] += 1
                examples.setdefault("not finite", f"{label} {pattern}: {bad}")
            counts["released"] += bool(info["released"])
            counts["in slot"] += bool(info["in_slot"])
            if info["released"]:
                inside = overlap(env, args.depth)
                speed = float(np.linalg.norm(env.world.sim.velocity(env.world.flyer)[0]))
                if inside and speed > args.rest:
                    counts["in_flight_overlap"] += 1
                elif inside:
                    names = "+".join(name for name, _ in inside)
                    counts["ends inside " + names] += 1
                    deepest = max(d for _, d in inside)
                    examples.setdefault("inside", []).append(
                        f"{label} {pattern} {action.tolist()}: {names} by {1000 * deepest:.1f} mm"
                    )
        env.close()
    summary = {
        "tosses": done,
        "boxes": len(boxes),
        "crash": counts.pop("crash", 0),
        "not_finite": counts.pop("not finite", 0) + counts.pop("reset obs not finite", 0),
        "ends_inside": sum(v for k, v in counts.items() if k.startswith("ends inside")),
        **{k: v for k, v in sorted(counts.items())},
        "examples": examples,
        "seconds": round(time.perf_counter() - t0),
    }
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
