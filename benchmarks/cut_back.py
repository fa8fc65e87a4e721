"""
Cut a finished ``sb3-toss train`` run back to its crowd stage's start, optionally with
another crowd ranker (``--crowd-value``, ``--crowd-touch``) or another seed for the crowd
stage (``--seed``: its tosses and its ranker's first weights), so that ``sb3-toss train
--resume`` redoes only the crowd stage. ``--crowd-pick touch`` (a run with a touch head)
writes the finished model that chooses by its touch head instead, with no crowd stage.

The crowd stage never changes the critic or its optimizer state, so both come from the
finished model; the ranker's weights are those the run's own seeded main-stage build
gives, as a fresh run of the new setting would carry into its crowd stage. The log keeps
the prior and main stages' rows and the checkpoint points at the crowd stage's start.
Cut back with the run's own setting, the resumed run gives the finished one back bit for
bit (checked on O1: every weight and all 39,000 rows of the log).

Usage::

    python benchmarks/cut_back.py report/seed0/runs/O1 runs/O1-cut --crowd-value 1
    sb3-toss train --resume runs/O1-cut
    python benchmarks/cut_back.py runs/O1-touch runs/O1-pick --crowd-pick touch

A touch head (``--crowd-touch 1``) learns in the main stage, so a run whose main stage had
none cannot be cut back to one.
"""

import argparse
import json
import shutil
from dataclasses import replace
from pathlib import Path

from stable_baselines3.common.vec_env import DummyVecEnv

from sb3_toss.bdqn import BranchingDQN
from sb3_toss.errors import UsageError
from sb3_toss.training import Progress, TrainConfig, _toss_env, build_model, env_kwargs


def cut_back(
    src: Path,
    dst: Path,
    crowd_value: bool,
    crowd_touch: bool | None = None,
    seed: int | None = None,
    crowd_pick: str | None = None,
) -> int:
    """Write the cut-back run into ``dst``; return the log's rows kept. ``None``: the run's
    own setting."""
    state = src / "checkpoint" / "state.json"
    if not state.exists() or not Progress.load(state).finished:
        raise UsageError(f"{src}: not a finished run")
    config = TrainConfig.load(src / "config.json")
    if crowd_touch and not config.crowd_touch:
        raise UsageError(f"{src}: its main stage trained no touch head")
    config = replace(
        config,
        crowd_value=crowd_value,
        crowd_touch=config.crowd_touch if crowd_touch is None else crowd_touch,
        seed=config.seed if seed is None else seed,
        crowd_pick=config.crowd_pick if crowd_pick is None else crowd_pick,
    )
    if config.crowd_pick == "touch" and config.crowd_episodes:
        config = replace(config, crowd_episodes=None)  # the touch pick has no crowd stage
    if not config.crowd:
        raise UsageError(f"{src}: the run has no crowd stage")
    env = DummyVecEnv([lambda: _toss_env(**env_kwargs(config, "main"))])
    fresh = build_model(config, env, stage="main")
    old = BranchingDQN.load(src / "model.zip", device="cpu").get_parameters()
    new = fresh.get_parameters()
    policy = {k: v if "crowd" in k else old["policy"][k] for k, v in new["policy"].items()}
    names = [n for n, _ in fresh.policy.q_net.named_parameters()]
    ranker = {i for i, n in enumerate(names) if n.startswith("crowd")}
    optimizer = old["policy.optimizer"]
    # The critic's parameters come first, so their indices are the same in both; the ranker's
    # and a touch head's (whose optimizer is its own) are left fresh.
    optimizer = {
        "state": {i: s for i, s in optimizer["state"].items() if i not in ranker},
        "param_groups": new["policy.optimizer"]["param_groups"],
    }
    parameters = {"policy": policy, "policy.optimizer": optimizer}
    if fresh.touch_optimizer is not None:
        parameters["touch_optimizer"] = old["touch_optimizer"]
    fresh.set_parameters(parameters, exact_match=True)
    env.close()
    dst.mkdir(parents=True)
    fresh.save(dst / "model.zip")
    config.save(dst / "config.json")
    shutil.copy(src / "prior.zip", dst / "prior.zip")
    lines = (src / "rewards.csv").read_bytes().splitlines(keepends=True)
    kept = [line for line in lines if not line.startswith(b"crowd,")]
    (dst / "rewards.csv").write_bytes(b"".join(kept))
    (dst / "checkpoint").mkdir()
    # Without a crowd stage the run is finished as it stands.
    finished = config.n_crowd_episodes == 0
    progress = {"stage": "main" if finished else "crowd", "timesteps": 0, "finished": finished,
                "model": None, "replay_buffer": None, "log_bytes": sum(map(len, kept))}  # fmt: skip
    (dst / "checkpoint" / "state.json").write_text(json.dumps(progress))
    return len(kept) - 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", help="a finished run folder")
    parser.add_argument("out", help="a new folder for the cut-back run")
    parser.add_argument("--crowd-value", type=int, choices=[0, 1], default=1)
    parser.add_argument("--crowd-touch", type=int, choices=[0, 1], help="default: the run's")
    parser.add_argument("--seed", type=int, help="the crowd stage's seed (default: the run's)")
    parser.add_argument("--crowd-pick", choices=["ranker", "touch"], help="default: the run's")
    args = parser.parse_args()
    src, dst = Path(args.run), Path(args.out)
    if dst.exists():
        parser.error(f"{dst}: exists")
    try:
        touch = None if args.crowd_touch is None else bool(args.crowd_touch)
        rows = cut_back(src, dst, bool(args.crowd_value), touch, args.seed, args.crowd_pick)
    except UsageError as exc:
        parser.error(str(exc))
    resume = (
        "finished"
        if Progress.load(dst / "checkpoint" / "state.json").finished
        else (f"resume with sb3-toss train --resume {dst}")
    )
    print(f"{dst}: {rows} tosses of the prior and main stages; {resume}")


if __name__ == "__main__":
    main()
