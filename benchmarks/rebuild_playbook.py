"""
A training run's crowd playbook built again for another number of crowd tosses, on a copy
of the run: whether a run's among-boxes results come from its playbook's size or from its
crowd stage. The copy's ``model.zip`` holds the new playbook (the crowd stage's ranker
unchanged), its ``playbook.csv`` the new halving's log; score it with ``sb3-toss
pt-table``, ``evaluate`` and ``arrange`` as any model.

Usage::

    python benchmarks/rebuild_playbook.py report/seed0/runs/O1 runs/O1-pb6000 --crowd-tosses 6000
"""

import argparse
import shutil
import time
from pathlib import Path

from sb3_toss.errors import UsageError


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", type=Path, help="a finished run folder of sb3-toss train")
    parser.add_argument("copy", type=Path, help="a new folder for the copy")
    parser.add_argument("--crowd-tosses", type=int, default=6000, help="size it for these")
    args = parser.parse_args()
    if args.crowd_tosses < 1:
        parser.error(f"--crowd-tosses {args.crowd_tosses}: must be at least 1")
    if not (args.run / "playbook.csv").is_file():
        parser.error(f"{args.run}: no finished training run with a playbook")
    if args.copy.exists():
        parser.error(f"{args.copy}: exists already")

    from sb3_toss.models import load_toss_model
    from sb3_toss.training import TrainConfig, _playbook_stage

    try:
        config = TrainConfig.load(args.run / "config.json")
        shutil.copytree(args.run, args.copy)
        timings = args.copy / "timings.csv"
        if timings.is_file():  # the copy's timings hold its own playbook, not the run's
            lines = timings.read_text().splitlines(keepends=True)
            timings.write_text("".join(ln for ln in lines if not ln.startswith("playbook,")))
        model = load_toss_model(str(args.copy / "model.zip"))
    except (OSError, ValueError, UsageError) as exc:
        shutil.rmtree(args.copy, ignore_errors=True)  # no half-made copy is left behind
        parser.error(f"{args.run}: {exc}")
    start = time.perf_counter()
    _playbook_stage(config, args.copy, False, model, args.crowd_tosses)
    print(
        f"playbook for {args.crowd_tosses} crowd tosses: {time.perf_counter() - start:.1f} s "
        f"-> {args.copy / 'model.zip'}"
    )


if __name__ == "__main__":
    main()
