"""
Table I counted at several in-place tolerances, from one pt-table run's tosses.

A toss succeeds when its box rests in its slot and no box already in the container moved by
more than a tolerance (``sb3_toss.envs.toss.IN_PLACE_TOLERANCE``, the slot's clearance, by
default). ``sb3-toss pt-table --raw`` keeps every toss's ``in_slot`` and ``neighbour_push``,
so the same tosses can be counted at any tolerance without tossing again; "none" counts
``in_slot`` alone, as success was counted before the rule. Printed per object and tolerance:
Table I's mean over the 12 C-patterns, its Spearman rank correlation with the paper's, and
every C-pattern's rate.

Usage::

    sb3-toss pt-table --model report/seed0/runs/O1/model.zip --object O1 --trials 30 \\
        --raw pt_raw.csv
    python benchmarks/in_place.py pt_raw.csv --mm 4 6 8 10 20
"""

import argparse
import math
import sys

import pandas as pd

from sb3_toss.envs.toss import IN_PLACE_TOLERANCE
from sb3_toss.patterns import ALL_CPATTERNS, paper_table, spearman


def rates(raw: pd.DataFrame, tolerance: float) -> dict[str, float]:
    """Success [%] per C-pattern with boxes allowed to move ``tolerance`` metres."""
    ok = raw["in_slot"].astype(bool) & (raw["neighbour_push"] <= tolerance)
    return (100.0 * ok.groupby(raw["cpattern"]).mean()).to_dict()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("raw", help="CSV of sb3-toss pt-table --raw")
    parser.add_argument(
        "--mm",
        type=float,
        nargs="+",
        default=[4.0, 1000 * IN_PLACE_TOLERANCE, 8.0, 10.0, 20.0],
        help="tolerances in millimetres (default 4, the clearance, 8, 10, 20)",
    )
    args = parser.parse_args()
    bad = [m for m in args.mm if not (m >= 0.0 and math.isfinite(m))]
    if bad:
        parser.exit(2, f"in_place.py: --mm {bad[0]}: must be a finite length >= 0\n")
    try:
        raw = pd.read_csv(args.raw)
    except (OSError, ValueError) as err:
        parser.exit(2, f"in_place.py: {args.raw}: {err}\n")
    missing = {"object", "cpattern", "in_slot", "neighbour_push"} - set(raw.columns)
    if missing:
        parser.exit(
            2, f"in_place.py: {args.raw}: not a pt-table --raw CSV (no {sorted(missing)})\n"
        )
    paper = {p.name: r for p, r in paper_table().items() if r is not None}
    names = [p.name for p in ALL_CPATTERNS]
    print(f"{'object':6} {'tolerance':>9} {'mean':>5} {'rho':>5}  " + " ".join(names))
    for obj, tosses in raw.groupby("object"):
        for label, tol in [*((f"{m:g} mm", m / 1000) for m in args.mm), ("none", math.inf)]:
            r = rates(tosses, tol)
            measured = [n for n in names if n in r and n in paper]
            rho = spearman([r[n] for n in measured], [paper[n] for n in measured])
            cells = " ".join(f"{r.get(n, math.nan):6.0f}" for n in names)
            mean = sum(r.values()) / len(r)
            print(f"{obj:6} {label:>9} {mean:5.1f} {rho:5.2f}  {cells}")
    sys.stdout.flush()


if __name__ == "__main__":
    main()
