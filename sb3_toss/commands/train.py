"""``sb3-toss train``: the Tossing Motion Generator for one object."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from dataclasses import replace
from pathlib import Path

from sb3_toss.errors import UsageError

from .pt_table import add_arm_option, check_output


def train_threads(n_envs: int) -> int:
    """Torch threads for a training run: SB3 steps the simulators and the network in turn,
    so with subprocess simulators the network's search can use the cores they leave idle
    meanwhile (with two simulators on two cores, the prior and main stages took 12 min 10 s
    with two threads against 13 min 52 s with one);
    at most two, the most measured, and one with the simulator in the same process."""
    return max(1, min(n_envs, os.cpu_count() or 1, 2))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train the toss for one object (prior-knowledge stage, then the main reward)",
        description="Train a BranchingDQN on Toss-v0 with the paper's protocol "
        "(default 1000 episodes x 30 tosses, after a prior-knowledge stage).",
    )
    what = p.add_mutually_exclusive_group()
    what.add_argument("--object", default=None, help="O1, O2 or O3 (any of O1-O3, U1-U3)")
    what.add_argument(
        "--size",
        type=float,
        nargs=3,
        metavar=("W", "D", "H"),
        help="custom box width, depth, height in mm",
    )
    p.add_argument("--episodes", type=int, default=None, help="main-stage episodes (1000)")
    p.add_argument(
        "--prior-episodes",
        type=int,
        default=None,
        help="prior-knowledge episodes (default episodes/10; 0 skips the stage)",
    )
    p.add_argument("--n-envs", type=int, default=None, help="simulators in subprocesses (1)")
    p.add_argument("--seed", type=int, default=None, help="seed (0)")
    p.add_argument(
        "--time-budget",
        type=float,
        default=None,
        metavar="MINUTES",
        help="wall time the run should take (15; 0: none): the crowd stage ends early, and "
        "its playbook is built smaller, where they would overrun it",
    )
    p.add_argument(
        "--paper-state",
        action="store_true",
        default=None,
        help="the paper's 4-value observation with one fixed target slot",
    )
    p.add_argument(
        "--cpattern",
        default=None,
        help="train in this C-pattern only, e.g. C1F1M0 (default: see --neighbours)",
    )
    p.add_argument(
        "--neighbours",
        action="store_true",
        default=None,
        help="main-stage tosses among movable neighbours too, a C-pattern drawn from the 12 "
        "per episode (default: no movable neighbour around the slot)",
    )
    p.add_argument(
        "--head",
        choices=("branching", "sequential", "critic", "landing"),
        default=None,
        help="Q-heads: the landing critic (where the box lands), the action-in critic of the "
        "reward, sequential heads or the paper's branching heads",
    )
    p.add_argument(
        "--paper-learner",
        action="store_true",
        help="the paper's learner exactly: branching heads, gamma 0.8, eq. 1's exploration over "
        "the whole run, no relabelling",
    )
    add_arm_option(
        p, "robot of the toss: the fast hand alone (default) or the full arm", default=None
    )
    p.add_argument(
        "--config",
        default=None,
        help="JSON config to start from (a run's config.json, or tune --best)",
    )
    p.add_argument("--run-dir", default=None, help="output folder (runs/<object>-seed<seed>)")
    p.add_argument(
        "--resume",
        default=None,
        metavar="RUN_DIR",
        help="continue an interrupted run from its checkpoint",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run in --run-dir (by default a folder holding a run is refused)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config entry, the value as JSON (e.g. --set gamma=0.5 --set "
        "net_arch=[64,64] --set reward.beta=3); may be repeated",
    )
    p.add_argument(
        "--save-freq",
        type=int,
        default=None,
        help="tosses between checkpoints (config checkpoint_every, 3000; 0: only on Ctrl-C)",
    )
    p.add_argument(
        "--eval-freq",
        type=int,
        default=0,
        help="main-stage tosses between evaluations by SB3's EvalCallback (eval/mean_reward, "
        "eval/success_rate; best model in <run>/eval/); 0: none",
    )
    p.add_argument("--eval-episodes", type=int, default=2, help="episodes per evaluation (2)")
    p.add_argument("--tensorboard-log", default=None, help="TensorBoard folder (default <run>/tb)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def _parse_sets(items: list[str]) -> dict:
    """``--set`` items as config changes; ``reward.<name>`` entries go into ``reward``."""
    import json

    changes: dict = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise UsageError(f"--set {item!r}: expected KEY=VALUE, e.g. gamma=0.5")
        try:
            value = json.loads(text)
        except ValueError:
            value = text  # a bare word: a string (e.g. head=critic)
        if key.startswith("reward."):
            changes.setdefault("reward", {})[key.removeprefix("reward.")] = value
        else:
            changes[key] = value
    return changes


# Flags that choose what a run trains: a resumed run has them in its config already.
_RUN_FLAGS = (
    "object", "size", "episodes", "prior_episodes", "n_envs", "seed", "paper_state",
    "cpattern", "neighbours", "head", "arm", "config", "run_dir", "set", "save_freq",
    "time_budget",
)  # fmt: skip


def _config(args: argparse.Namespace):
    from sb3_toss.training import TrainConfig, check_new_run

    if args.resume is not None:
        given = [n for n in _RUN_FLAGS if getattr(args, n) not in (None, False, [])]
        if args.paper_learner:
            given.append("paper_learner")
        if given or args.overwrite:
            flags = ", ".join("--" + n.replace("_", "-") for n in given or ["overwrite"])
            raise UsageError(f"--resume continues a run with its own config.json: drop {flags}")
        run_dir = Path(args.resume)
        if not run_dir.is_dir():
            raise UsageError(f"--resume '{run_dir}': no such run folder")
        config = TrainConfig.load(run_dir / "config.json")
        saved = json.loads((run_dir / "config.json").read_text())
        # A run from before the playbook, or before its diagonal entries, the model among its
        # candidates or the open container's entries, continues as it was trained: without them.
        before = {
            "crowd_playbook": False,
            "playbook_diagonal": False,
            "playbook_model": False,
            "playbook_open": False,
        }
        config = replace(config, **{k: v for k, v in before.items() if k not in saved})
        return config, run_dir
    config = TrainConfig.load(args.config) if args.config else TrainConfig()
    changes = {}
    if args.object is not None:
        changes.update(object_name=args.object, size_mm=None)
    if args.size is not None:
        if any(v <= 0 for v in args.size):
            bad = next(v for v in args.size if v <= 0)
            raise UsageError(f"--size {bad:g}: box sides must be positive (mm)")
        changes["size_mm"] = tuple(args.size)
    # Flag -> smallest allowed value (paper_state is a switch).
    for name, lowest in (("episodes", 1), ("prior_episodes", 0), ("n_envs", 1), ("seed", 0)):
        value = getattr(args, name)
        if value is not None:
            if value < lowest:
                flag = "--" + name.replace("_", "-")
                raise UsageError(f"{flag} {value}: must be {lowest} or more")
            changes[name] = value
    if args.paper_learner:
        from sb3_toss.training import PAPER_LEARNER

        changes.update(PAPER_LEARNER)
    if args.paper_state:
        changes["paper_state"] = True
    if args.head is not None:
        changes["head"] = args.head
    if args.cpattern is not None:
        changes["cpattern"] = args.cpattern
    if args.neighbours:
        changes["neighbours"] = True
    if args.arm is not None:
        changes["arm"] = args.arm
    if args.time_budget is not None:
        if not math.isfinite(args.time_budget) or args.time_budget < 0:
            raise UsageError(f"--time-budget {args.time_budget:g}: minutes, 0 (none) or more")
        changes["time_budget"] = args.time_budget * 60.0 if args.time_budget > 0 else None
    if args.save_freq is not None:
        if args.save_freq < 0:
            raise UsageError(f"--save-freq {args.save_freq}: must be 0 or more")
        changes["checkpoint_every"] = args.save_freq
    sets = _parse_sets(args.set)
    if "reward" in sets:
        sets["reward"] = config.reward.replace(**sets["reward"])
    unknown = sorted(set(sets) - set(config.to_dict()))
    if unknown:
        raise UsageError(f"--set {unknown[0]}: not a config entry")
    changes.update(sets)
    config = replace(config, **changes)
    run_dir = Path(args.run_dir or f"runs/{config.label}-seed{config.seed}")
    check_output(str(run_dir), "--run-dir", folder=True)
    if not args.overwrite:
        check_new_run(run_dir)
    return config, run_dir


def _evaluation(args: argparse.Namespace, config, run_dir: Path):
    """Extra callbacks per stage: SB3's EvalCallback in the main stage (``--eval-freq``)."""
    if args.eval_freq < 0 or args.eval_episodes < 1:
        raise UsageError(
            f"--eval-freq {args.eval_freq} / --eval-episodes {args.eval_episodes}: need "
            "0 or more / 1 or more"
        )
    if not args.eval_freq:
        return None

    def factory(stage: str) -> list:
        if stage != "main":
            return []
        from dataclasses import replace as copy

        from stable_baselines3.common.callbacks import EvalCallback

        from sb3_toss.training import make_vec_env

        env = make_vec_env(copy(config, n_envs=1), "main", seed_offset=10_000)
        return [
            EvalCallback(
                env,
                n_eval_episodes=args.eval_episodes,
                eval_freq=max(1, args.eval_freq // config.n_envs),  # counted in env steps
                log_path=str(run_dir / "eval"),
                best_model_save_path=str(run_dir / "eval"),
                verbose=0,
            )
        ]

    return factory


def run(args: argparse.Namespace) -> int:
    config, run_dir = _config(args)  # validates before anything heavy is imported
    callbacks = _evaluation(args, config, run_dir)
    if args.tensorboard_log is not None:
        check_output(args.tensorboard_log, "--tensorboard-log", folder=True)
    import torch as th

    from sb3_toss.training import train

    th.set_num_threads(train_threads(config.n_envs))

    stages = f"{config.n_prior_episodes} prior + {config.episodes} main"
    if config.n_crowd_episodes:
        stages += f" + {config.n_crowd_episodes} crowd"
    stages += f" episodes x {config.episode_length} tosses"
    if config.playbook:
        stages += ", then the crowd playbook"
    print(
        f"training {config.label}: {stages}, {config.n_envs} env(s), seed {config.seed} "
        f"-> {run_dir}"
    )
    try:
        train(
            config,
            run_dir,
            resume=args.resume is not None,
            overwrite=args.overwrite,
            progress_bar=not args.no_progress and sys.stderr.isatty(),
            callback_factory=callbacks,
            tensorboard_log=args.tensorboard_log,
        )
    except KeyboardInterrupt:
        print(
            f"interrupted: checkpoint in {run_dir / 'checkpoint'}; continue with "
            f"sb3-toss train --resume {run_dir}",
            file=sys.stderr,
        )
        raise
    print(f"model: {run_dir / 'model.zip'}\nreward curve: {run_dir / 'reward_curve.png'}")
    return 0
