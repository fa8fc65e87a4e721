"""``sb3-toss evaluate``: the Task Determinator's brute-force search over policy patterns.

The 48 environments (``sb3_toss.envs.arrangement``) are simulated once per mode and seed;
every policy pattern of the ranking (``--table paper`` or a measured pt-table CSV) is scored
from those outcomes: f1, f2 and f1 + f2, the best pattern, a CSV and a bar chart like the
paper's Fig. 5b.
"""

from __future__ import annotations

import argparse
from pathlib import Path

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
from sb3_toss.errors import UsageError, first_line


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="f1, f2, f1 + f2 per policy pattern on 48 environments")
    add_model_options(p)
    p.add_argument("--object", default="O1", help="object to arrange (default O1)")
    p.add_argument(
        "--table",
        default="paper",
        help="PT success table for the ranking: 'paper' or a pt-table CSV (pattern,rate)",
    )
    p.add_argument("--seeds", type=int, default=1, help="repetitions per environment (grasps)")
    p.add_argument(
        "--retry-failed",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="charge a failed toss the time of the PP that must follow it (f2; default on: "
        "without it a toss never lowers f1 + f2 and all-PT always wins)",
    )
    p.add_argument("--out", default="evaluate.csv", help="scores per policy pattern (CSV)")
    p.add_argument("--raw", default=None, help="CSV of every simulation (optional)")
    p.add_argument("--plot", default="evaluate.png", help="bar chart like Fig. 5b (PNG)")
    p.set_defaults(run=run)


def rates_from_table(text: str) -> dict:
    """C-pattern -> PT success rate from ``paper`` or a CSV with columns pattern, rate."""
    from sb3_toss.patterns import paper_table, parse_cpattern

    if text == "paper":
        return paper_table()
    import pandas as pd

    path = Path(text)
    if not path.is_file():
        raise UsageError(f"--table {text!r} not found (give 'paper' or a pt-table CSV)")
    try:
        frame = pd.read_csv(path)
    except Exception as exc:  # whatever pandas' parsers and decompressors raise on bad input
        raise UsageError(f"--table {text!r} is not a readable CSV: {first_line(exc)}") from None
    if not {"pattern", "rate"} <= set(frame.columns):
        raise UsageError(f"{text}: a rate table needs columns 'pattern' and 'rate'")
    rates = {}
    for pattern, rate in zip(frame["pattern"], frame["rate"], strict=True):
        rates[parse_cpattern(str(pattern))] = None if pd.isna(rate) else float(rate)
    return rates


def plot_scores(scores, best, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [s.name for s in scores]
    x = np.arange(len(scores))
    fig, ax = plt.subplots(figsize=(7.0, 3.6))
    ax.bar(x - 0.2, [s.f1 for s in scores], 0.4, label="function1 (f1, accuracy)")
    ax.bar(x + 0.2, [s.f2 for s in scores], 0.4, label="function2 (f2, efficiency)")
    ax.plot(x, [s.total for s in scores], "k.-", label="f1 + f2")
    ax.axvline(best.index, color="red", lw=2, label=f"chosen: {best.name}")
    ax.set_xticks(x, names)
    ax.set_ylabel("value")
    ax.set_ylim(0, 2.05)
    ax.set_title(title)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from sb3_toss.determinator import best_policy
    from sb3_toss.envs.arrangement import (
        Simulator,
        evaluate_policy_patterns,
        evaluation_set,
        outcome_row,
    )
    from sb3_toss.envs.scene import Grid
    from sb3_toss.objects import get_object
    from sb3_toss.patterns import policy_patterns, rank_cpatterns

    if not 1 <= args.seeds <= MAX_TRIALS:
        raise UsageError(f"--seeds {args.seeds}: must be 1 to {MAX_TRIALS}")
    check_jobs(args.n_jobs)
    check_output(args.out, "--out", (".csv",))
    check_output(args.raw, "--raw", (".csv",))
    check_output(args.plot, "--plot", (".png",))
    obj = get_object(args.object)
    rates = rates_from_table(args.table)
    policies = policy_patterns(rank_cpatterns(rates))
    paths = model_paths(args)
    tosser = load_tosser(paths, args)

    envs = evaluation_set(obj)
    seeds = list(range(args.seeds))
    sim = Simulator(obj, tosser, args.arm) if args.n_jobs == 1 else None
    try:
        tasks, outcomes, scores = evaluate_policy_patterns(
            obj.name,
            envs,
            seeds,
            policies,
            Grid(obj).spacing,
            {obj.name: sim} if sim else None,
            worker_spec(paths, args),
            args.n_jobs,
            not args.no_progress,
            args.retry_failed,
        )
    finally:
        if sim is not None:
            sim.close()
    best = best_policy(scores)

    frame = pd.DataFrame(
        [
            {
                "policy": s.name,
                "f1": s.f1,
                "f2": s.f2,
                "f1+f2": s.total,
                "tossed": " ".join(sorted(p.name for p in s.tossed)),
                "best": s.index == best.index,
            }
            for s in scores
        ]
    )
    out = out_path(args.out)
    frame.to_csv(out, index=False)
    if args.raw:
        rows = [outcome_row(o, e, m, s, r) for (o, e, m, s), r in zip(tasks, outcomes, strict=True)]
        pd.DataFrame(rows).to_csv(out_path(args.raw), index=False)
    pp = [r for (_, _, m, _), r in zip(tasks, outcomes, strict=True) if m == "PP"]
    pt = [r for (_, _, m, _), r in zip(tasks, outcomes, strict=True) if m == "PT"]
    t_pp = sum(r.motion_time for r in pp) / len(pp)
    t_pt = sum(r.motion_time for r in pt) / len(pt)

    print_table(
        f"Policy patterns for {obj.name} on {len(envs)} environments x {args.seeds} seed(s), "
        f"ranking from {args.table}",
        ["policy", "f1", "f2", "f1+f2", "tossed C-patterns"],
        [
            [
                s.name + (" *" if s.index == best.index else ""),
                fmt(s.f1, 3),
                fmt(s.f2, 3),
                fmt(s.total, 3),
                str(len(s.tossed)),
            ]
            for s in scores
        ],
    )
    print(f"best policy pattern: {best.name} (f1 + f2 = {best.total:.3f}); the paper found P6")
    print(
        f"simulations: {len(tasks)}; mean motion time PP {t_pp:.2f} s, PT {t_pt:.2f} s "
        f"(PT/PP = {t_pt / t_pp:.2f}); succeeded (in slot, the other boxes in place): "
        f"PP {sum(r.success for r in pp)}/{len(pp)}, PT {sum(r.success for r in pt)}/{len(pt)}"
    )
    print(f"scores CSV: {out}")
    if args.plot:
        plot = out_path(args.plot)
        plot_scores(scores, best, plot, f"Policy patterns for {obj.name} ({args.table} ranking)")
        print(f"bar chart: {plot}")
    return 0
