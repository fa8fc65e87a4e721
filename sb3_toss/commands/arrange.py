"""``sb3-toss arrange``: the paper's end-to-end test, 12 boxes preplaced and 8 placed by a
policy pattern, success rate and completion time per trial and overall."""

from __future__ import annotations

import argparse

from sb3_toss.commands.evaluate import rates_from_table
from sb3_toss.commands.pt_table import (
    MAX_TRIALS,
    add_model_options,
    check_jobs,
    check_output,
    fmt,
    load_tosser,
    model_paths,
    out_path,
    print_table,
    worker_spec,
)
from sb3_toss.errors import UsageError

# The paper's real-robot results (Sec. V): success rate [%], completion time [s] of 8 tasks.
PAPER_RESULTS = {"P3": (88.0, 112.0), "P6": (86.0, 80.0), "P9": (68.0, 76.0)}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("arrange", help="arrangement run: 12 preplaced, 8 placed by a policy")
    add_model_options(p)
    p.add_argument("--object", default="O1", help="object to arrange (default O1)")
    p.add_argument("--policy", default="P6", help="policy pattern (default P6)")
    p.add_argument("--compare", nargs="+", default=None, help="several policies, e.g. P3 P6 P9")
    p.add_argument("--trials", type=int, default=10, help="trials per policy (default 10)")
    p.add_argument("--table", default="paper", help="ranking table: 'paper' or a pt-table CSV")
    p.add_argument("--out", default="arrange.csv", help="per-trial results (CSV)")
    p.add_argument("--raw", default=None, help="CSV of every placement (optional)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from sb3_toss.envs.arrangement import Simulator, run_trials
    from sb3_toss.objects import get_object
    from sb3_toss.patterns import parse_policy_pattern, policy_patterns, rank_cpatterns

    if not 1 <= args.trials <= MAX_TRIALS:
        raise UsageError(f"--trials {args.trials}: must be 1 to {MAX_TRIALS}")
    check_jobs(args.n_jobs)
    check_output(args.out, "--out", (".csv",))
    check_output(args.raw, "--raw", (".csv",))
    obj = get_object(args.object)
    # The paper's P0..P9 always exist: a measured table with fewer distinct rates (ties,
    # few trials) tosses every pattern from its last rank on.
    paper = policy_patterns(rank_cpatterns(rates_from_table("paper")))
    policies = policy_patterns(rank_cpatterns(rates_from_table(args.table)), len(paper))
    names = args.compare or [args.policy]
    indices = [parse_policy_pattern(n, len(policies)) for n in names]
    chosen = [(f"P{i}", policies[i]) for i in indices]
    paths = model_paths(args)
    tosser = load_tosser(paths, args)

    sim = Simulator(obj, tosser, args.arm) if args.n_jobs == 1 else None
    placements = []
    try:
        for name, tossed in chosen:
            rows = run_trials(
                obj.name,
                tossed,
                args.trials,
                args.seed,
                simulator=sim,
                spec=worker_spec(paths, args),
                n_jobs=args.n_jobs,
                progress=not args.no_progress,
                desc=f"arranging {name}",
            )
            for r in rows:
                r["policy"] = name
            placements += rows
    finally:
        if sim is not None:
            sim.close()
    frame = pd.DataFrame(placements)
    trials = (
        frame.groupby(["policy", "trial"])
        .agg(
            success_rate=("success", "mean"),
            completion_time=("motion_time", "sum"),
            n_pt=("mode", lambda m: int((m == "PT").sum())),
        )
        .reset_index()
    )
    trials["success_rate"] *= 100.0
    out = out_path(args.out)
    trials.to_csv(out, index=False)
    if args.raw:
        frame.to_csv(out_path(args.raw), index=False)

    if len(chosen) == 1:
        name = chosen[0][0]
        print_table(
            f"{name} on {obj.name}: per trial",
            ["trial", "success [%]", "time [s]", "PT placements"],
            [
                [str(t.trial), fmt(t.success_rate), fmt(t.completion_time, 1), str(t.n_pt)]
                for t in trials.itertuples()
            ],
        )
    rows = []
    for name, _ in chosen:
        sub = trials[trials["policy"] == name]
        per = frame[frame["policy"] == name]
        t_pp = per.loc[per["mode"] == "PP", "motion_time"].mean()
        t_pt = per.loc[per["mode"] == "PT", "motion_time"].mean()
        paper = PAPER_RESULTS.get(name)
        rows.append(
            [
                name,
                fmt(sub["success_rate"].mean()),
                fmt(sub["completion_time"].mean(), 1),
                fmt(t_pp, 2),
                fmt(t_pt, 2),
                fmt(paper[0]) if paper else "-",
                fmt(paper[1]) if paper else "-",
            ]
        )
    print_table(
        f"Arrangement of 8 {obj.name} boxes after 12 preplaced, {args.trials} trials "
        "(ours: simulated motion time; paper: real robot, repair excluded)",
        ["policy", "success [%]", "time [s]", "s per PP", "s per PT", "paper [%]", "paper [s]"],
        rows,
    )
    print(f"per-trial CSV: {out}")
    return 0
