"""
How well the time budget foresaw a run's playbook: from a training run's ``timings.csv``,
the crowd stage's pace per toss, the playbook's tosses against the most it could make, its
seconds, its seconds per toss as a share of the crowd stage's (the budget takes
``PLAYBOOK_TOSS_SHARE`` for it), the budget's estimate against what it took, and the run's
total time.

Usage::

    python benchmarks/playbook_time.py runs/O1 runs/O3
"""

import argparse
from pathlib import Path

import pandas as pd

from sb3_toss.errors import UsageError
from sb3_toss.training import (
    PLAYBOOK_TOSS_SHARE,
    TrainConfig,
    playbook_most_tosses,
    playbook_seconds,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("runs", type=Path, nargs="+", help="run folders of sb3-toss train")
    args = parser.parse_args()
    rows = []
    for run in args.runs:
        try:
            config = TrainConfig.load(run / "config.json")
            # A resumed part has a row for each of its pieces.
            timings = pd.read_csv(run / "timings.csv").groupby("part", sort=False).sum()
        except (OSError, KeyError, ValueError, UsageError) as exc:
            parser.error(f"{run}: not a training run with timings.csv ({exc})")
        if not {"crowd", "playbook"} <= set(timings.index):
            parser.error(f"{run}: timings.csv has no crowd stage and playbook")
        crowd, book = timings.loc["crowd"], timings.loc["playbook"]
        pace = crowd.seconds / crowd.tosses
        most = playbook_most_tosses(config, int(crowd.tosses))
        estimate = playbook_seconds(config, int(crowd.tosses), pace)
        rows.append(
            {
                "run": str(run),
                "crowd tosses": int(crowd.tosses),
                "crowd ms/toss": round(1000 * pace, 1),
                "playbook tosses": int(book.tosses),
                "most": most,
                "playbook s": round(book.seconds, 1),
                "share per toss": round(book.seconds / (most * pace), 3),
                "estimate s": round(estimate, 1),
                "all parts s": round(timings.seconds.sum(), 1),
            }
        )
    print(pd.DataFrame(rows).to_string(index=False))
    print(f"(the budget's share per toss: {PLAYBOOK_TOSS_SHARE})")


if __name__ == "__main__":
    main()
