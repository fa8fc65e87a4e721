"""
A training run's main-stage reward curve in numbers: the mean total reward per episode over
its first and last episodes, and the share of its last tosses upright in their slot. Then,
per row of the grid, how many main-stage tosses were aimed there, how many came to rest
along the swing plane within half a slot's pitch of that row's distance (whatever slot
they were aimed at: what the landing critic learns that row from), and the share of the
tosses aimed there that landed in their slot.

Usage::

    python benchmarks/reward_summary.py report/seed0/runs/O1 --first 100 --last 200
"""

import argparse
import json
from pathlib import Path

import pandas as pd

from sb3_toss.envs.robot import plane_distance
from sb3_toss.envs.scene import ARM_BASE_XY, Grid
from sb3_toss.objects import custom_object, get_object


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder of sb3-toss train")
    parser.add_argument("--first", type=int, default=100, help="first episodes")
    parser.add_argument("--last", type=int, default=200, help="last episodes")
    args = parser.parse_args()
    if min(args.first, args.last) < 1:
        parser.error(f"--first {args.first} and --last {args.last} must be at least 1")
    if not (args.run / "rewards.csv").is_file() or not (args.run / "config.json").is_file():
        parser.error(f"{args.run}: no rewards.csv and config.json of a training run")
    try:
        config = json.loads((args.run / "config.json").read_text())
    except ValueError as exc:
        parser.error(f"{args.run}/config.json: {exc}")
    log = pd.read_csv(args.run / "rewards.csv")
    main_stage = log[log.stage == "main"]
    # Episodes are counted per simulator: one episode is one (episode, env) pair.
    episodes = main_stage.groupby(["episode", "env"], sort=True)
    totals = episodes.reward.sum()
    length = int(episodes.size().median())
    last_tosses = main_stage.tail(args.last * length)
    print(
        f"{len(totals)} main-stage episodes of {length} tosses: mean total reward "
        f"{totals.head(args.first).mean():.1f} over the first {args.first}, "
        f"{totals.tail(args.last).mean():.1f} over the last {args.last}; "
        f"{last_tosses.in_slot.mean():.1%} of the last {len(last_tosses)} tosses in slot"
    )
    if config.get("paper_state"):
        return  # one slot: no rows to compare
    obj = custom_object(*config["size_mm"]) if config.get("size_mm") else None
    grid = Grid(obj or get_object(config["object_name"]))
    aimed_row = main_stage.slot.str.split("-").str[0].astype(int)
    # As written by pandas, "True"/"False"; compared as text in case the column read as object.
    rest = main_stage.landing_s[main_stage.released.astype(str) == "True"]
    for row in range(grid.rows):
        distance = plane_distance(grid.slot_center(row, grid.cols // 2), ARM_BASE_XY)
        landed = int(((rest - distance).abs() < grid.pitch[0] / 2).sum())
        aimed = main_stage[aimed_row == row]
        print(
            f"row {row} ({distance:.2f} m along the plane): {len(aimed)} tosses aimed there, "
            f"{aimed.in_slot.mean():.1%} of them in slot; {landed} "
            f"({landed / len(main_stage):.1%} of all) came to rest at that distance"
        )


if __name__ == "__main__":
    main()
