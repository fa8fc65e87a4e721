"""
How hard each row is: random tosses at one slot per row, sorted by where physics alone
(the swing's ballistic landing, :mod:`sb3_toss.envs.ballistic`) would put them.

For every row, ``--tosses`` uniformly random actions at the middle slot with no neighbouring
boxes (C2F2M0 in rows 0 and 3, by the container's walls; C1F1M0 inside). Printed per row:
the share in slot of all tosses, of the released tosses whose ballistic landing is within
``--window`` of the slot's centre (aimed right, as far as flight goes), and of those split by
the tool's tilt at the landing (a box that arrives tilted tips over). This is what the
learner must find in each row: the aimed-right tosses that also land softly and upright.

Usage::

    python benchmarks/landing_by_row.py --tosses 3000
"""

import argparse
import json
import time

import gymnasium as gym
import numpy as np

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.envs.ballistic import FEATURES, toss_features
from sb3_toss.envs.robot import plane_distance
from sb3_toss.envs.scene import ARM_BASE_XY


def row_tosses(row: int, args: argparse.Namespace) -> dict[str, float]:
    env = gym.make(
        "sb3_toss/Toss-v0",
        object_name=args.object,
        cpattern="C2F2M0" if row in (0, 3) else "C1F1M0",
    )
    slot = (row, 2)
    try:
        env.reset(seed=args.seed + row, options={"slot": slot})
        env.action_space.seed(args.seed + row)
        target = plane_distance(env.unwrapped.world.grid.slot_center(*slot), ARM_BASE_XY)
        actions, in_slot, released = [], [], []
        for _ in range(args.tosses):
            action = env.action_space.sample()
            _, _, _, truncated, info = env.step(action)
            actions.append(action)
            in_slot.append(bool(info["in_slot"]))
            released.append(bool(info["released"]))
            if truncated:
                env.reset(options={"slot": slot})
    finally:
        env.close()
    features = toss_features(np.asarray(actions))
    in_slot, released = np.asarray(in_slot), np.asarray(released)
    land = features[:, FEATURES.index("land_s")]
    tilt = np.abs(features[:, FEATURES.index("land_tilt")])
    aimed = released & (np.abs(land - target) < args.window)
    upright = aimed & (tilt < args.tilt)
    return {
        "row": row,
        "distance_m": round(target, 3),
        "in_slot": round(float(in_slot.mean()), 4),
        "aimed": int(aimed.sum()),
        "in_slot_if_aimed": round(float(in_slot[aimed].mean()), 3) if aimed.any() else None,
        "aimed_upright": int(upright.sum()),
        "in_slot_if_aimed_upright": round(float(in_slot[upright].mean()), 3)
        if upright.any()
        else None,
        "in_slot_if_aimed_tilted": round(float(in_slot[aimed & ~upright].mean()), 3)
        if (aimed & ~upright).any()
        else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=3000, help="random tosses per row")
    parser.add_argument("--object", default="O1")
    parser.add_argument("--window", type=float, default=0.07, help="ballistic aim window (m)")
    parser.add_argument(
        "--tilt", type=float, default=0.8, help="tool tilt at landing counted upright (rad)"
    )
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.tosses < 1:
        parser.error(f"--tosses {args.tosses}: must be at least 1")
    t0 = time.perf_counter()
    for row in range(4):
        print(json.dumps(row_tosses(row, args)), flush=True)
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
