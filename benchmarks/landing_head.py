"""
The landing critic fitted offline to a training run's logged tosses, against that run's own
model, both scored by greedy tosses in physics at every slot.

The tosses come from ``<run>/rewards.csv`` (main stage, target-conditioned observation):
each one's grasp, slot, action and landing. They fill a ``LandingReplayBuffer`` as the env
would have, and ``BranchingDQN.train`` fits a landing critic to them for ``--updates``
gradient steps: the same code as online training, on data another learner gathered. So the
comparison asks whether the landing critic makes more of the same tosses than the run's
learner did. ``--candidates`` and ``--sweeps`` set the acting search.

Usage::

    python benchmarks/landing_head.py runs/O1 --tosses 20000 60000 --updates 8000
    python benchmarks/landing_head.py runs/O1 --sweeps 0 2 --candidates 512 2048
    python benchmarks/landing_head.py runs/O1 --tosses 60000 --bins 0 0.01 --seeds 0 1
"""

import argparse
import itertools
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from stable_baselines3.common.logger import configure

from sb3_toss import BranchingDQN
from sb3_toss.accuracy import slot_accuracy
from sb3_toss.envs.ballistic import aimed_starts_spec
from sb3_toss.envs.landing import LandingReplayBuffer
from sb3_toss.envs.relabel import TossRelabeller
from sb3_toss.envs.toss_env import GraspRanges, TossEnv
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.reward import RewardConfig


def logged_tosses(run: Path, n: int, obj) -> tuple[np.ndarray, np.ndarray, list[dict]]:
    """Observations, actions and landing infos of the first ``n`` main-stage tosses."""
    log = pd.read_csv(run / "rewards.csv")
    log = log[log.stage == "main"].head(n)
    relabeller = TossRelabeller(obj, RewardConfig())
    bounds = GraspRanges().bounds(obj)
    grasp_cols = ["grasp_horizontal", "grasp_vertical", "grasp_angle", "grasp_width"]
    raw = log[grasp_cols].to_numpy()
    grasp = 2.0 * (raw - bounds[:, 0]) / (bounds[:, 1] - bounds[:, 0]) - 1.0
    slots = [tuple(map(int, s.split("-"))) for s in log.slot]
    obs = np.column_stack([grasp, [relabeller.target_code(s) for s in slots]])
    actions = log[[f"a{i}" for i in range(6)]].to_numpy()
    plane = np.array([relabeller.plane[relabeller.index(s)] for s in slots])
    infos = [
        {
            "released": bool(r.released),
            "d_z": float(r.d_z),
            "landing_s": float(p + r.dx_signed),
            "dx_signed": float(r.dx_signed),
            "dy_signed": float(r.dy_signed),
            "in_slot": bool(r.in_slot),
        }
        for r, p in zip(log.itertuples(), plane, strict=True)
    ]
    return obs.astype(np.float32), actions, infos


def fit(obs, actions, infos, obj, args, seed: int, bin_width: float) -> BranchingDQN:
    env = TossEnv(object_name=obj.name)
    policy_kwargs = {
        "head": "critic",
        "action_features": "toss-ballistic",
        "search_starts": aimed_starts_spec(obj),
        "starts_in_training": True,
        "sweeps": 0,
        "landing": {"window": list(args.window)} | ({"bin": bin_width} if bin_width else {}),
    }
    model = BranchingDQN(
        "MlpPolicy",
        env,
        seed=seed,
        device="cpu",
        gamma=0.0,
        batch_size=args.batch,
        buffer_size=len(obs),
        replay_buffer_class=LandingReplayBuffer,
        policy_kwargs=policy_kwargs,
    )
    model.set_logger(configure(None, []))
    for i in range(len(obs)):
        model.replay_buffer.add(
            obs[i : i + 1], obs[i : i + 1], actions[i : i + 1], np.zeros(1), np.zeros(1), [infos[i]]
        )
    model.train(args.updates, args.batch)
    env.close()
    return model


def score(model, obj, args, seed: int) -> tuple[float, list[float]]:
    table = slot_accuracy(model, {"object_name": obj.name}, args.per_slot, 1000 + seed)
    rows = table.groupby("row")["in_slot"].sum() / (5 * args.per_slot)
    return float(table.in_slot.sum() / len(table) / args.per_slot), rows.round(3).tolist()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", type=Path, help="a run folder of sb3-toss train")
    parser.add_argument("--tosses", type=int, nargs="+", default=[20000], help="first N tosses")
    parser.add_argument("--updates", type=int, default=8000, help="gradient steps")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--candidates", type=int, nargs="+", default=[2048])
    parser.add_argument("--sweeps", type=int, nargs="+", default=[0])
    parser.add_argument("--per-slot", type=int, default=10, help="greedy tosses per slot")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument(
        "--window", type=float, nargs=2, default=[0.04, 0.03], help="landing window (m)"
    )
    parser.add_argument(
        "--bins",
        type=float,
        nargs="+",
        default=[0.0],
        help="histogram bin widths of the rest positions (m); 0: Gaussian",
    )
    parser.add_argument("--run-model", action="store_true", help="score the run's model too")
    args = parser.parse_args()
    if min(*args.tosses, args.updates, args.batch, args.per_slot, *args.candidates) < 1:
        parser.error("--tosses, --updates, --batch, --per-slot, --candidates must be >= 1")
    if min(*args.window) <= 0 or min(args.sweeps) < 0 or min(args.bins) < 0:
        parser.error(
            f"--window {args.window} must be positive, --sweeps {args.sweeps} and "
            f"--bins {args.bins} >= 0"
        )
    if not (args.run / "rewards.csv").is_file() or not (args.run / "config.json").is_file():
        parser.error(f"{args.run}: no rewards.csv and config.json of a training run")
    th.set_num_threads(1)
    config = json.loads((args.run / "config.json").read_text())
    if config.get("paper_state"):
        parser.error(f"{args.run}: a paper-state run has no target slots to fit landings for")
    obj = get_object(config.get("object_name", "O1"))
    if args.run_model:
        rate, rows = score(load_toss_model(args.run / "model.zip"), obj, args, 0)
        print(json.dumps({"model": "run", "in_slot": round(rate, 3), "rows": rows}), flush=True)
    for n in args.tosses:
        obs, actions, infos = logged_tosses(args.run, n, obj)
        for seed, bin_width in itertools.product(args.seeds, args.bins):
            t0 = time.perf_counter()
            model = fit(obs, actions, infos, obj, args, seed, bin_width)
            fit_s = time.perf_counter() - t0
            for k in args.candidates:
                for sweeps in args.sweeps:
                    model.q_net.set_act_search(k, sweeps)
                    rate, rows = score(model, obj, args, seed)
                    record = {"model": "landing", "tosses": len(obs), "seed": seed}
                    record |= {"window": args.window, "bin": bin_width}
                    record |= {"candidates": k, "sweeps": sweeps, "in_slot": round(rate, 3)}
                    print(json.dumps(record | {"rows": rows, "fit_s": round(fit_s)}), flush=True)


if __name__ == "__main__":
    main()
