"""
A training run's main-stage reward curve in numbers: the mean total reward per episode over
its first and last episodes, and the share of its last tosses upright in their slot.

Usage::

    python benchmarks/reward_summary.py report/seed0/runs/O1 --first 100 --last 200
"""

import argparse
from pathlib import Path

import pandas as pd


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder of sb3-toss train")
    parser.add_argument("--first", type=int, default=100, help="first episodes")
    parser.add_argument("--last", type=int, default=200, help="last episodes")
    args = parser.parse_args()
    if min(args.first, args.last) < 1:
        parser.error(f"--first {args.first} and --last {args.last} must be at least 1")
    if not (args.run / "rewards.csv").is_file():
        parser.error(f"{args.run}: no rewards.csv of a training run")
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


if __name__ == "__main__":
    main()
