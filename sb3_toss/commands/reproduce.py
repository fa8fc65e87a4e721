"""``sb3-toss reproduce``: the paper's tables and figures, rebuilt, in one report.

Every stage is one of the other subcommands run in this process, writing into the report
folder; a stage whose output exists is skipped, an interrupted training resumes from its
checkpoint, so a stopped ``reproduce`` continues where it was.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

from sb3_toss.errors import UsageError

from .pt_table import check_output

TRAINED = ("O1", "O2", "O3")
#: The arrangement's CSVs: ranked by the seed's own Table I, and by the paper's
OWN_RANKING, PAPER_RANKING = "arrange_own.csv", "arrange.csv"


@dataclass(frozen=True)
class Budget:
    """How much each stage does (``--quick`` or the paper's)."""

    episodes: int | None  # main-stage episodes per object (None: the paper's 1000)
    trials: int  # pt-table tosses per C-pattern
    eval_seeds: int  # evaluate: repetitions of the 48 environments
    arrange_trials: int  # arrange: trials per policy pattern
    per_slot: int  # toss accuracy: greedy tosses per slot


QUICK = Budget(episodes=100, trials=5, eval_seeds=1, arrange_trials=2, per_slot=3)
FULL = Budget(episodes=None, trials=90, eval_seeds=3, arrange_trials=10, per_slot=15)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce",
        help="train what is needed and rebuild the paper's tables and figures in one report",
        description="Fig. 5a, Table I, Fig. 5b, the P3/P6/P9 arrangement, Table II and the "
        "toss accuracy per slot, beside the paper's values, as report.html and report.md.",
    )
    p.add_argument("--out", default="report", help="report folder (default report/)")
    p.add_argument("--quick", action="store_true", help="small budgets (minutes), labelled quick")
    p.add_argument("--objects", nargs="+", default=list(TRAINED), help="trained objects (O1 O2 O3)")
    p.add_argument("--seeds", type=int, default=1, help="training seeds (spread shown)")
    p.add_argument("--n-envs", type=int, default=2, help="simulators per training run (2)")
    p.add_argument(
        "--no-progress", action="store_true", help="no progress bars (over and within stages)"
    )
    p.set_defaults(run=run)


@dataclass(frozen=True)
class Stage:
    """One step of the report: a subcommand's argv, or (``seed`` set) the toss accuracy."""

    label: str
    done: Path  # the file that marks it finished
    argv: tuple[str, ...] = ()
    seed: int | None = None

    @property
    def finished(self) -> bool:
        """Whether an earlier call finished it: its file exists and, for a training run, the
        run's checkpoint says it is over (``model.zip`` is written at the main stage's end
        too, before the crowd stage)."""
        if not self.done.exists():
            return False
        state = self.done.parent / "checkpoint" / "state.json"
        if self.argv[:1] != ("train",) or not state.exists():
            return True
        from sb3_toss.training import Progress

        return Progress.load(state).finished

    @property
    def command(self) -> str:
        if self.seed is not None:
            return f"# toss accuracy per slot, seed {self.seed}: sb3_toss.report.slot_accuracy"
        return "sb3-toss " + " ".join(self.argv)


def _stages(args: argparse.Namespace, budget: Budget, out: Path) -> list[Stage]:
    """Every stage of every seed, in order."""
    stages = []
    quiet = ["--no-progress"] if args.no_progress else []  # each stage's own bar otherwise
    for seed in range(args.seeds):
        root = out / f"seed{seed}"
        models = [f"{o}={root / 'runs' / o / 'model.zip'}" for o in args.objects]
        for obj in args.objects:
            run = root / "runs" / obj
            argv = ["train", "--object", obj, "--seed", str(seed), "--run-dir", str(run)]
            argv += ["--n-envs", str(args.n_envs), *quiet]
            if budget.episodes is not None:
                argv += ["--episodes", str(budget.episodes)]
            stages.append(Stage(f"train {obj} seed {seed}", run / "model.zip", tuple(argv)))
        first = args.objects[0]
        common = ["--models", *models, "--seed", str(seed), *quiet]
        tables = ["pt-table", *common, "--object", first, "--trials", str(budget.trials)]
        tables += ["--objects", *args.objects, "U1", "U2", "U3"]
        tables += ["--out", str(root / "table1.csv"), "--out2", str(root / "table2.csv")]
        evaluate = ["evaluate", *common, "--object", first, "--table", str(root / "table1.csv")]
        evaluate += ["--seeds", str(budget.eval_seeds), "--out", str(root / "evaluate.csv")]
        evaluate += ["--plot", str(root / "fig5b.png")]
        # Ranked by this seed's own Table I, as the determinator ranks: the robot tosses
        # where it knows it lands. Then by the paper's, so that P3, P6 and P9 also toss the
        # paper's C-patterns, as its robot did.
        arrange = ["arrange", *common, "--object", first, "--compare", "P3", "P6", "P9"]
        arrange += ["--trials", str(budget.arrange_trials)]
        own = [*arrange, "--table", str(root / "table1.csv"), "--out", str(root / OWN_RANKING)]
        arrange += ["--table", "paper", "--out", str(root / PAPER_RANKING)]
        stages += [
            Stage(f"Tables I and II seed {seed}", root / "table2.csv", tuple(tables)),
            Stage(f"Fig. 5b seed {seed}", root / "evaluate.csv", tuple(evaluate)),
            Stage(f"arrangement seed {seed}", root / OWN_RANKING, tuple(own)),
            Stage(
                f"arrangement by the paper's ranking seed {seed}",
                root / PAPER_RANKING,
                tuple(arrange),
            ),
            Stage(f"toss accuracy seed {seed}", root / "accuracy.csv", seed=seed),
        ]
    return stages


def run(args: argparse.Namespace) -> int:
    from sb3_toss.objects import get_object

    if not 1 <= args.seeds <= 10:
        raise UsageError(f"--seeds {args.seeds}: must be 1 to 10")
    if args.n_envs < 1:
        raise UsageError(f"--n-envs {args.n_envs}: must be at least 1")
    names = [get_object(o).name for o in args.objects]
    bad = [n for n in names if n not in TRAINED]
    if bad or len(set(names)) != len(names):
        raise UsageError(f"--objects {' '.join(args.objects)}: distinct trained objects (O1-O3)")
    args.objects = names
    check_output(args.out, "--out", folder=True)
    out = Path(args.out)
    budget = QUICK if args.quick else FULL
    stages = _stages(args, budget, out)

    from tqdm import tqdm

    from sb3_toss.cli import main
    from sb3_toss.report import build_report, slot_accuracy

    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    bar = tqdm(stages, desc="reproduce", unit="stage", disable=args.no_progress)
    for stage in bar:
        bar.set_postfix_str(stage.label)
        if stage.finished:
            continue  # finished in an earlier call
        if stage.seed is not None:
            root = out / f"seed{stage.seed}"
            models = {o: root / "runs" / o / "model.zip" for o in args.objects}
            table = slot_accuracy(models, budget.per_slot, stage.seed)
            table.to_csv(stage.done, index=False)
            continue
        argv = list(stage.argv)
        if argv[0] == "train" and (stage.done.parent / "checkpoint" / "state.json").exists():
            quiet = ["--no-progress"] if args.no_progress else []
            argv = ["train", "--resume", str(stage.done.parent), *quiet]
        code = main(argv)
        if code != 0:
            raise UsageError(f"stage '{stage.label}' failed (exit {code}); rerun to continue")
    elapsed = time.perf_counter() - started
    commands = [stage.command for stage in stages]
    html, md = build_report(
        out,
        args.objects,
        args.seeds,
        quick=args.quick,
        budget=budget,
        seconds=elapsed,
        commands=commands,
    )
    print(f"report: {html} and {md} ({elapsed / 60:.1f} min this call)")
    return 0
