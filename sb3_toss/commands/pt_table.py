"""``sb3-toss pt-table``: PT success rate per C-pattern (Table I), per object (Table II).

Also holds the option helpers the other Task Determinator commands share (models per
object, jobs, output paths).
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from sb3_toss.errors import UsageError

PT_TABLE_SEED = 7  # environments of pt-table, distinct from the evaluation set's seed
# Tosses per C-pattern: 10,000 is hours of simulation already; more is a typo.
MAX_TRIALS = 10_000


# --------------------------------------------------------------------------- shared helpers


def add_model_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default=None, help="BranchingDQN .zip trained on Toss-v0")
    p.add_argument(
        "--models",
        nargs="+",
        default=None,
        metavar="OBJ=PATH",
        help="one model per trained object, e.g. O1=o1.zip O2=o2.zip O3=o3.zip",
    )
    add_trust_option(p)
    p.add_argument("--n-jobs", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--seed", type=int, default=0, help="base seed")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_arm_option(
        p,
        "robot of the tosses: the fast hand alone (default) or the full arm; placements "
        "always use the full arm",
    )


def add_trust_option(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--trust-model",
        action="store_true",
        help="load models with SB3's full loader, which runs code pickled in the file (only "
        "for files you trust; by default nothing in a model file is unpickled)",
    )


def model_loader(args: argparse.Namespace):
    """The picklable path -> model function for this command's ``--trust-model``."""
    import functools

    from sb3_toss.models import load_toss_model

    return functools.partial(load_toss_model, trusted=bool(args.trust_model))


def worker_spec(paths: dict[str, str], args: argparse.Namespace):
    from sb3_toss.envs.arrangement import WorkerSpec

    return WorkerSpec(paths, args.arm, model_loader(args))


def add_arm_option(p: argparse.ArgumentParser, help: str, default: str | None = "hand") -> None:
    """``--arm hand|full``: the robot that tosses (see ``World(arm=...)``)."""
    p.add_argument("--arm", choices=("hand", "full"), default=default, help=help)


def model_paths(args: argparse.Namespace, default_object: str = "O1") -> dict[str, str]:
    """Trained object -> model path from ``--model`` (for ``--object``) and ``--models``."""
    from sb3_toss.objects import TRAINED, get_object

    paths: dict[str, str] = {}
    if args.model is not None:
        name = get_object(getattr(args, "object", None) or default_object).name
        if name not in TRAINED:
            raise UsageError(f"--model is for a trained object (O1-O3), not {name}")
        paths[name] = args.model
    for item in args.models or []:
        if "=" not in item:
            raise UsageError(f"--models {item!r}: expected OBJ=PATH, e.g. O1=o1.zip")
        name, path = item.split("=", 1)
        name = get_object(name).name
        if name not in TRAINED:
            raise UsageError(f"--models {item!r}: only trained objects (O1-O3) have models")
        paths[name] = path
    if not paths:
        raise UsageError("give a toss model: --model PATH or --models O1=PATH ...")
    return paths


def check_jobs(n_jobs: int) -> None:
    if n_jobs < 1:
        raise UsageError(f"--n-jobs {n_jobs}: must be at least 1")


def load_tosser(paths: dict[str, str], args: argparse.Namespace):
    """The models, each checked to be for the object it is given for."""
    from sb3_toss.envs.arrangement import Tosser
    from sb3_toss.models import check_trained_object

    tosser = Tosser.from_paths(paths, model_loader(args))
    for name, model in tosser.models.items():
        check_trained_object(model, name, paths[name])
    return tosser


def out_path(text: str) -> Path:
    """An output file checked by :func:`check_output`, its folder made (at write time)."""
    path = Path(text)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def check_output(
    text: str | None, flag: str, suffixes: tuple[str, ...] = (), folder: bool = False
) -> None:
    """Refuse an output path that cannot be written, before any work starts.

    :param text: the path given (``None``: not given, nothing to check)
    :param flag: the option, for the message
    :param suffixes: the endings allowed (lower case, with the dot); empty: any
    :param folder: the output is a folder rather than a file
    """
    if text is None:
        return
    path = Path(text)
    if suffixes and path.suffix.lower() not in suffixes:
        raise UsageError(f"{flag} {text}: must end in {' or '.join(suffixes)}")
    if path.exists() and path.is_dir() != folder:
        raise UsageError(f"{flag} {text}: is {'a file' if folder else 'a folder'}")
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    # A path through a regular file, e.g. notes.txt/out.csv, cannot be created.
    if not parent.is_dir():
        raise UsageError(f"{flag} {text}: {str(parent)!r} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {text}: {str(parent)!r} is not writable")


def print_table(title: str, columns: list[str], rows: list[list[str]]) -> None:
    """A table on the terminal (rich when it is installed)."""
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:
        print(title)
        print("  ".join(f"{c:>10}" for c in columns))
        for row in rows:
            print("  ".join(f"{c:>10}" for c in row))
        return
    table = Table(title=title)
    for c in columns:
        table.add_column(c, justify="right")
    for row in rows:
        table.add_row(*row)
    Console().print(table)


def fmt(value: float | None, digits: int = 0) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


# --------------------------------------------------------------------------- pt-table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pt-table", help="PT success rate per C-pattern (paper Table I; Table II per object)"
    )
    add_model_options(p)
    p.add_argument("--object", default="O1", help="object of Table I (default O1)")
    p.add_argument("--trials", type=int, default=10, help="tosses per C-pattern (default 10)")
    p.add_argument(
        "--objects", nargs="+", default=None, help="Table II objects, e.g. O1 O2 O3 U1 U2 U3"
    )
    p.add_argument(
        "--patterns", nargs="+", default=None, help="Table II C-patterns (default the paper's)"
    )
    p.add_argument("--out", default="pt_table.csv", help="CSV of Table I (default pt_table.csv)")
    p.add_argument("--out2", default="pt_table2.csv", help="CSV of Table II")
    p.add_argument("--raw", default=None, help="CSV of every toss (optional)")
    p.set_defaults(run=run)


def _measure(obj_names, patterns, trials, args, tosser, paths):
    """Success [%] per (object, C-pattern) from ``trials`` tosses each."""
    from sb3_toss.envs.arrangement import Simulator, evaluation_set, run_tasks
    from sb3_toss.objects import get_object

    tasks = []
    for name in obj_names:
        obj = get_object(name)
        envs = evaluation_set(
            obj, per_pattern=trials, seed=PT_TABLE_SEED + args.seed, patterns=patterns
        )
        tasks += [(name, env, "PT", 0) for env in envs]
    sims = None
    if args.n_jobs == 1:
        sims = {name: Simulator(get_object(name), tosser, args.arm) for name in obj_names}
    outcomes = run_tasks(
        tasks, sims, worker_spec(paths, args), args.n_jobs, not args.no_progress, "tossing"
    )
    if sims:
        for s in sims.values():
            s.close()
    from sb3_toss.envs.arrangement import outcome_row

    rows = [
        outcome_row(o, env, mode, seed, out)
        for (o, env, mode, seed), out in zip(tasks, outcomes, strict=True)
    ]
    rates: dict[tuple[str, str], float] = {}
    for name in obj_names:
        for pattern in patterns:
            hits = [
                r["success"] for r in rows if r["object"] == name and r["cpattern"] == pattern.name
            ]
            rates[(name, pattern.name)] = 100.0 * sum(hits) / len(hits)
    return rates, rows


def run(args: argparse.Namespace) -> int:
    import pandas as pd

    from sb3_toss.objects import get_object
    from sb3_toss.patterns import (
        ALL_CPATTERNS,
        paper_table,
        paper_table2,
        parse_cpattern,
        spearman,
    )

    if not 1 <= args.trials <= MAX_TRIALS:
        raise UsageError(f"--trials {args.trials}: must be 1 to {MAX_TRIALS}")
    check_jobs(args.n_jobs)
    check_output(args.out, "--out", (".csv",))
    check_output(args.out2, "--out2", (".csv",))
    check_output(args.raw, "--raw", (".csv",))
    obj = get_object(args.object)
    objects = [get_object(n).name for n in args.objects] if args.objects else []
    patterns2 = (
        [parse_cpattern(p) for p in args.patterns]
        if args.patterns
        else [parse_cpattern(p) for p in ("C4F2M2", "C5F3M2", "C3F1M2")]
    )
    paths = model_paths(args)
    tosser = load_tosser(paths, args)

    rates, raw = _measure([obj.name], ALL_CPATTERNS, args.trials, args, tosser, paths)
    paper = paper_table()
    table1 = pd.DataFrame(
        [
            {
                "pattern": p.name,
                "n_contacts": p.n_contacts,
                "n_fixed": p.n_fixed,
                "rate": rates[(obj.name, p.name)],
                "paper": paper[p],
                "trials": args.trials,
            }
            for p in ALL_CPATTERNS
        ]
    )
    both = table1.dropna(subset=["paper"])
    rho = spearman(both["rate"].to_list(), both["paper"].to_list())
    out = out_path(args.out)
    table1.to_csv(out, index=False)

    rows = []
    for f in (1, 2, 3):
        cells = []
        for c in range(1, 6):
            match = [p for p in ALL_CPATTERNS if p.n_fixed == f and p.n_contacts == c]
            if not match:
                cells.append("")
                continue
            p = match[0]
            cells.append(f"{fmt(rates[(obj.name, p.name)])} ({fmt(paper[p])})")
        rows.append([str(f), *cells])
    print_table(
        f"Table I: PT success [%] for {obj.name}, ours (paper), {args.trials} tosses each",
        ["N^F \\ N^C", "1", "2", "3", "4", "5"],
        rows,
    )
    print(
        f"Spearman rank correlation with the paper's Table I: {fmt(rho, 3)} "
        f"(over {len(both)} measured patterns)"
    )
    print(f"Table I CSV: {out}")

    if objects:
        rates2, raw2 = _measure(objects, patterns2, args.trials, args, tosser, paths)
        raw += raw2
        paper2 = paper_table2()
        records = []
        for p in patterns2:
            for name in objects:
                ref = paper2.get(p, {}).get(name)
                records.append(
                    {
                        "pattern": p.name,
                        "object": name,
                        "model": tosser.model_for(get_object(name))[0],
                        "rate": rates2[(name, p.name)],
                        "paper": ref,
                        "trials": args.trials,
                    }
                )
        table2 = pd.DataFrame(records)
        out2 = out_path(args.out2)
        table2.to_csv(out2, index=False)
        rows2 = []
        for p in patterns2:
            cells = []
            for name in objects:
                ref = paper2.get(p, {}).get(name)
                cells.append(f"{fmt(rates2[(name, p.name)])} ({fmt(ref)})")
            rows2.append([p.name, *cells])
        used = ", ".join(f"{n}->{tosser.model_for(get_object(n))[0]}" for n in objects)
        print_table(
            f"Table II: PT success [%] per object, ours (paper); models {used}",
            ["C-pattern", *objects],
            rows2,
        )
        print(f"Table II CSV: {out2}")
    if args.raw:
        pd.DataFrame(raw).to_csv(out_path(args.raw), index=False)
    return 0
