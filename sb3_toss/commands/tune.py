"""``sb3-toss tune``: Optuna study of the reward parameters (local, or many machines)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from sb3_toss.errors import UsageError

TINY = {"episodes": 10, "prior_episodes": 1, "episode_length": 30}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "tune",
        help="tune alpha, beta and the reward thresholds with Optuna",
        description="Run an Optuna study: each trial trains a BranchingDQN on a small budget "
        "with sampled reward parameters and is scored by its placement accuracy (mean f1) "
        "on a fixed evaluation set. --best prints the best parameters and saves them as a "
        "config for `sb3-toss train --config`.",
    )
    p.add_argument(
        "--n-trials",
        metavar="N",
        type=int,
        default=None,
        help="finished trials the study should have (a stopped study resumes up to it)",
    )
    p.add_argument(
        "--best",
        action="store_true",
        help="print the best parameters, save them as a train config, export results",
    )
    p.add_argument(
        "--storage",
        metavar="URL",
        default=None,
        help="SQLAlchemy URL of the study (default sqlite:///<study-dir>/study.db); "
        "postgresql://user:password@host:5432/db lets workers on many machines join",
    )
    p.add_argument("--study-name", metavar="NAME", default=None, help="study name (toss-<object>)")
    p.add_argument(
        "--study-dir",
        metavar="DIR",
        default=None,
        help="folder for trial runs, trials.csv and plots (studies/<study-name>)",
    )
    p.add_argument(
        "--n-jobs", metavar="N", type=int, default=1, help="worker processes on this machine (1)"
    )
    p.add_argument("--object", metavar="NAME", default=None, help="object to tune for (O1)")
    p.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="base training config (JSON) the trials start from",
    )
    p.add_argument(
        "--episodes",
        metavar="E",
        type=int,
        default=None,
        help=f"main-stage episodes per trial ({TINY['episodes']})",
    )
    p.add_argument(
        "--prior-episodes",
        metavar="P",
        type=int,
        default=None,
        help=f"prior-knowledge episodes per trial ({TINY['prior_episodes']})",
    )
    p.add_argument(
        "--episode-length",
        metavar="L",
        type=int,
        default=None,
        help=f"tosses per episode ({TINY['episode_length']})",
    )
    p.add_argument(
        "--tune-lr-gamma",
        action="store_true",
        default=None,
        help="also tune learning rate and gamma",
    )
    p.add_argument(
        "--seed",
        metavar="S",
        type=int,
        default=None,
        help="sampler seed (worker k uses seed+k; give each machine its own); default random",
    )
    p.add_argument(
        "--eval-every",
        metavar="K",
        type=int,
        default=None,
        help="main-stage tosses between intermediate scores for the pruner (about 4 per trial)",
    )
    p.add_argument(
        "--eval-cases",
        metavar="N",
        type=int,
        default=None,
        help="size of the fixed evaluation set (24)",
    )
    p.add_argument("--pruner", choices=("median", "none"), default="median", help="(median)")
    p.add_argument(
        "--n-startup-trials",
        metavar="N",
        type=int,
        default=5,
        help="trials before the median pruner prunes (5)",
    )
    p.add_argument(
        "--heartbeat-interval",
        metavar="SEC",
        type=int,
        default=30,
        help="seconds between heartbeats of a running trial (30)",
    )
    p.add_argument(
        "--grace-period",
        metavar="SEC",
        type=int,
        default=90,
        help="seconds without heartbeat after which a trial is failed and retried (90)",
    )
    p.add_argument(
        "--max-retry",
        metavar="N",
        type=int,
        default=3,
        help="retries of a trial whose worker died (3)",
    )
    p.add_argument(
        "--no-paper-trial",
        action="store_true",
        help="do not start a new study with the paper's parameters as trial 0",
    )
    p.add_argument(
        "--output",
        metavar="FILE",
        default=None,
        help="with --best: config file (<study-dir>/best_config.json)",
    )
    p.set_defaults(run=run)


def _positive(args: argparse.Namespace, name: str, minimum: int = 1) -> None:
    value = getattr(args, name)
    if value is not None and value < minimum:
        flag = "--" + name.replace("_", "-")
        raise UsageError(f"{flag} {value}: must be {'0 or more' if minimum == 0 else 'at least 1'}")


def _names(args: argparse.Namespace) -> tuple[str, Path, str]:
    from sb3_toss.objects import get_object

    if args.object is not None:
        get_object(args.object)  # validates
    label = args.object
    if label is None and args.config:
        from sb3_toss.training import TrainConfig

        label = TrainConfig.load(args.config).label
    study_name = args.study_name or f"toss-{label or 'O1'}"
    study_dir = Path(args.study_dir) if args.study_dir else Path("studies") / study_name
    from sb3_toss.tuning.study import default_storage_url

    storage = args.storage or default_storage_url(study_dir)
    return study_name, study_dir, storage


def _settings(args: argparse.Namespace, study_dir: Path):
    """The settings of a new study, and those the user gave explicitly (to check on resume)."""
    from sb3_toss.training import TrainConfig
    from sb3_toss.tuning.objective import ObjectiveSettings, default_eval_every

    # A study tunes the reward, so it trains the critic that learns from the reward; the
    # default landing critic learns landings and would not see the parameters at all.
    base = TrainConfig.load(args.config) if args.config else TrainConfig(head="critic")
    if base.head == "landing":
        raise UsageError(
            f"{args.config}: head='landing' does not learn from the reward, which is what a "
            "study tunes; set head to 'critic', 'branching' or 'sequential'"
        )
    explicit = {}
    changes = {}
    for name in ("episodes", "prior_episodes", "episode_length"):
        value = getattr(args, name)
        if value is not None:
            explicit[name] = value
            changes[name] = value
        elif not args.config:
            changes[name] = TINY[name]
    if args.object is not None:
        explicit["object_name"] = args.object
        changes.update(object_name=args.object, size_mm=None)
    base = replace(base, **changes)
    # A trial's budget is small: learn from the first episode on, and checkpoint only when
    # interrupted (a trial is cheap to rerun).
    base = replace(
        base,
        learning_starts=min(base.learning_starts, base.episode_length),
        checkpoint_every=0,
    )
    settings = ObjectiveSettings(
        base=base,
        study_dir=str(study_dir),
        tune_lr_gamma=bool(args.tune_lr_gamma),
        eval_every=args.eval_every if args.eval_every is not None else default_eval_every(base),
    )
    if args.eval_cases is not None:
        settings = replace(settings, n_eval_cases=args.eval_cases)
    for name in ("tune_lr_gamma", "eval_every"):
        if getattr(args, name) is not None:
            explicit[name] = getattr(settings, name)
    if args.eval_cases is not None:
        explicit["n_eval_cases"] = args.eval_cases
    return settings, explicit


def _best(args: argparse.Namespace, study_name: str, study_dir: Path, url: str) -> int:
    from sb3_toss.tuning.study import (
        best_config,
        describe_best,
        export_results,
        load_study,
        open_storage,
        paper_reference,
    )

    storage = open_storage(url, args.heartbeat_interval, args.grace_period, args.max_retry)
    study = load_study(storage, study_name)
    config, trial = best_config(study)
    out = Path(args.output) if args.output else study_dir / "best_config.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    config.save(out)
    written = export_results(study, study_dir)
    print(describe_best(config, trial))
    reference = paper_reference(study)
    if reference:
        print(reference + " -- same budget, same evaluation set")
    b = study.user_attrs.get("sb3_toss_settings", {}).get("base", {})
    if b:
        print(
            f"tuned on {b['episodes']} main episodes x {b['episode_length']} tosses; the config "
            "carries the paper's budget (override with sb3-toss train --episodes)"
        )
    print(f"config: {out}  (sb3-toss train --config {out})")
    print("results: " + ", ".join(str(p) for p in written))
    return 0


def run(args: argparse.Namespace) -> int:
    for name in ("episodes", "episode_length", "n_jobs", "eval_cases", "max_retry"):
        _positive(args, name)
    for name in ("prior_episodes", "eval_every", "n_startup_trials"):
        _positive(args, name, minimum=0)
    if args.best and args.n_trials is not None:
        raise UsageError("--best reads a study; give it without --n-trials")
    if not args.best and args.n_trials is None:
        raise UsageError("give --n-trials N to run a study, or --best to read one")
    if args.n_trials is not None and args.n_trials < 1:
        raise UsageError(f"--n-trials {args.n_trials}: must be at least 1")
    if args.grace_period <= args.heartbeat_interval:
        raise UsageError(
            f"--grace-period {args.grace_period} must be longer than "
            f"--heartbeat-interval {args.heartbeat_interval}"
        )
    study_name, study_dir, url = _names(args)
    from .pt_table import check_output

    check_output(str(study_dir), "--study-dir", folder=True)
    check_output(args.output, "--output", (".json",))
    if url.startswith("sqlite:///") and url != "sqlite:///:memory:":
        check_output(url.removeprefix("sqlite:///"), "--storage")
    if args.best:
        return _best(args, study_name, study_dir, url)

    from sb3_toss.tuning.objective import TossObjective
    from sb3_toss.tuning.study import (
        WorkerSpec,
        create_or_load_study,
        export_results,
        make_pruner,
        make_sampler,
        n_finished,
        open_storage,
        run_workers,
        safe_url,
        trial_counts,
    )

    settings, explicit = _settings(args, study_dir)
    storage = open_storage(url, args.heartbeat_interval, args.grace_period, args.max_retry)
    study, settings = create_or_load_study(
        storage,
        study_name,
        settings,
        explicit,
        sampler=make_sampler(args.seed),
        pruner=make_pruner(args.pruner, args.n_startup_trials),
        enqueue_paper=not args.no_paper_trial,
    )
    before = n_finished(trial_counts(study))
    b = settings.base
    crowd = f" + {b.n_crowd_episodes} crowd" if b.n_crowd_episodes else ""
    print(
        f"study '{study_name}' in {safe_url(url)}: {before} of {args.n_trials} trials finished; "
        f"each trains {b.label} for {b.n_prior_episodes} prior + {b.episodes} main{crowd} episodes "
        f"x {b.episode_length} tosses, scored on {settings.n_eval_cases} fixed cases; "
        f"{args.n_jobs} worker(s) -> {study_dir}",
        flush=True,
    )
    spec = WorkerSpec(
        storage_url=url,
        study_name=study_name,
        n_trials=args.n_trials,
        sampler_seed=args.seed,
        pruner=args.pruner,
        n_startup_trials=args.n_startup_trials,
        heartbeat_interval=args.heartbeat_interval,
        grace_period=args.grace_period,
        max_retry=args.max_retry,
    )
    try:
        run_workers(spec, TossObjective(settings), args.n_jobs)
    except RuntimeError as exc:
        print(f"sb3-toss tune: {exc}", file=sys.stderr)
        return 1
    finally:
        export_results(study, study_dir)
    counts = trial_counts(study)
    summary = ", ".join(f"{v} {k.lower()}" for k, v in sorted(counts.items()))
    print(f"study '{study_name}': {summary}; trials.csv and plots in {study_dir}")
    if counts.get("COMPLETE"):
        print(
            f"best mean f1 {study.best_value:.4f} (trial {study.best_trial.number}); "
            f"sb3-toss tune --best --study-name {study_name}"
            + (f" --storage '{safe_url(url)}'" if args.storage else "")
        )
    return 0
