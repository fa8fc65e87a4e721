"""
Q-heads compared offline: fit each to the same logged random tosses, then toss greedily.

A fast loop for choosing a learner. Random tosses of ``Toss-v0`` are logged once (and reused
from ``--data``); each learner (a ``BranchingDQN`` with the given head) is fitted to them
offline, every toss a one-step episode, for ``--updates`` gradient steps; then
its greedy policy tosses ``--eval`` times in physics, on fresh scenes and grasps. Printed per
learner: the share of greedy tosses upright in their slot and the mean reward, beside random
actions.

The default is the paper's setting: the 4-value state, one fixed interior slot, C-pattern
C1F1M0 (no neighbours).

Usage::

    python benchmarks/offline_heads.py --updates 12000 --eval 200 --seeds 0 1 2
"""

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th
from stable_baselines3.common.utils import polyak_update

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss import BranchingDQN
from sb3_toss.objects import get_object
from sb3_toss.patterns import parse_cpattern

LEARNERS = {
    "critic": {"head": "critic"},
    "critic-ballistic": {"head": "critic", "action_features": "toss-ballistic"},
    "branching": {"head": "branching"},
    "sequential": {"head": "sequential"},
    "sequential-256": {"head": "sequential", "head_arch": [256, 256]},
    "sequential-value": {"head": "sequential", "prefix_code": "value"},
}


def make_env(args: argparse.Namespace) -> gym.Env:
    kwargs = {"object_name": args.object, "cpattern": args.cpattern}
    if args.paper_state:
        kwargs["paper_state"] = True
    return gym.make("sb3_toss/Toss-v0", **kwargs)


def setting(args: argparse.Namespace) -> str:
    """What a logged data set was tossed with; another setting's data is not reused."""
    state = "paper state" if args.paper_state else "target-conditioned"
    return f"{args.object}, {args.cpattern}, {state}, data seed {args.data_seed}"


def log_tosses(args: argparse.Namespace) -> dict[str, np.ndarray]:
    """Random tosses (observation, action, reward, in slot), logged or read back."""
    path = Path(args.data)
    if path.exists():
        try:
            with np.load(path) as stored:
                data = {k: stored[k] for k in stored.files}
            logged = str(data.pop("setting"))
        except (OSError, ValueError, KeyError) as exc:
            raise ValueError(
                f"--data {path}: not a data set this benchmark wrote ({exc})"
            ) from None
        if logged != setting(args):
            raise ValueError(
                f"--data {path}: logged for {logged}, not {setting(args)}; give another --data"
            )
        if len(data["reward"]) >= args.tosses:
            return {k: v[: args.tosses] for k, v in data.items()}
    env = make_env(args)
    obs_list, actions, rewards, in_slot = [], [], [], []
    try:
        obs, _ = env.reset(seed=args.data_seed)
        env.action_space.seed(args.data_seed)
        for _ in range(args.tosses):
            action = env.action_space.sample()
            next_obs, reward, _, truncated, info = env.step(action)
            obs_list.append(obs)
            actions.append(action)
            rewards.append(reward)
            in_slot.append(info["in_slot"])
            obs = env.reset()[0] if truncated else next_obs
    finally:
        env.close()
    data = {
        "obs": np.asarray(obs_list, np.float32),
        "action": np.asarray(actions, np.int64),
        "reward": np.asarray(rewards, np.float32),
        "in_slot": np.asarray(in_slot, bool),
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, setting=np.array(setting(args)), **data)
    return data


def fit(name: str, data: dict[str, np.ndarray], args: argparse.Namespace, seed: int):
    """The learner, fitted to ``data`` offline."""
    env = make_env(args)
    model = BranchingDQN(
        "MlpPolicy",
        env,
        seed=seed,
        device="cpu",
        buffer_size=len(data["reward"]),
        learning_starts=0,
        policy_kwargs=LEARNERS[name],
    )
    from stable_baselines3.common.logger import configure

    model.set_logger(configure(None, []))
    buffer = model.replay_buffer
    for obs, action, reward in zip(data["obs"], data["action"], data["reward"], strict=True):
        buffer.add(obs[None], obs[None], action[None], np.array([reward]), np.array([True]), [{}])
    target_every = model.target_update_interval
    done = 0
    while done < args.updates:
        n = min(target_every, args.updates - done)
        model.train(gradient_steps=n, batch_size=model.batch_size)
        polyak_update(model.q_net.parameters(), model.q_net_target.parameters(), 1.0)
        done += n
    env.close()
    return model


def score(model, args: argparse.Namespace, seed: int) -> tuple[float, float]:
    """In-slot share and mean reward of greedy (or, model None, random) tosses."""
    env = make_env(args)
    hits, total = 0, 0.0
    try:
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        for _ in range(args.eval):
            if model is None:
                action = env.action_space.sample()
            else:
                action, _ = model.predict(obs, deterministic=True)
            obs, reward, _, truncated, info = env.step(action)
            hits += bool(info["in_slot"])
            total += reward
            if truncated:
                obs, _ = env.reset()
    finally:
        env.close()
    return hits / args.eval, total / args.eval


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=12000, help="logged random tosses")
    parser.add_argument("--updates", type=int, default=6000, help="gradient steps per fit")
    parser.add_argument("--eval", type=int, default=300, help="greedy tosses per learner")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="fit seeds")
    parser.add_argument("--learners", nargs="+", default=list(LEARNERS), choices=list(LEARNERS))
    parser.add_argument("--object", default="O1")
    parser.add_argument("--cpattern", default="C1F1M0")
    parser.add_argument(
        "--target-conditioned",
        dest="paper_state",
        action="store_false",
        help="the 6-value observation (all slots) instead of the paper's state",
    )
    parser.add_argument("--data", default="runs/offline/tosses.npz", help="logged tosses")
    parser.add_argument("--data-seed", type=int, default=12345)
    args = parser.parse_args()
    for name in ("tosses", "updates", "eval"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} {getattr(args, name)}: must be at least 1")

    th.set_num_threads(1)  # small networks; and two of these may share a machine's cores
    t0 = time.perf_counter()
    try:
        get_object(args.object)
        parse_cpattern(args.cpattern)
        data = log_tosses(args)
    except ValueError as exc:
        parser.error(str(exc))
    print(
        f"{len(data['reward'])} random tosses of {args.object}, {args.cpattern}, "
        f"{'paper state' if args.paper_state else 'target-conditioned'}: in slot "
        f"{data['in_slot'].mean():.1%}, mean reward {data['reward'].mean():.2f} "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    print()
    print(f"{'learner':<12} {'seed':>4} {'in slot':>8} {'reward':>7} {'fit s':>6}")
    rows = {}
    for seed in args.seeds:
        hit, reward = score(None, args, 1000 + seed)
        rows.setdefault("random", []).append((hit, reward))
        print(f"{'random':<12} {seed:>4} {hit:8.1%} {reward:7.2f} {0:6.0f}")
        for name in args.learners:
            t0 = time.perf_counter()
            model = fit(name, data, args, seed)
            elapsed = time.perf_counter() - t0
            hit, reward = score(model, args, 1000 + seed)
            rows.setdefault(name, []).append((hit, reward))
            print(f"{name:<12} {seed:>4} {hit:8.1%} {reward:7.2f} {elapsed:6.0f}")
    print()
    print(f"{'learner':<12} {'in slot, mean (min-max)':>26} {'reward':>7}")
    for name, values in rows.items():
        hits = [v[0] for v in values]
        rewards = [v[1] for v in values]
        print(
            f"{name:<12} {np.mean(hits):12.1%} ({min(hits):.1%}-{max(hits):.1%}) "
            f"{np.mean(rewards):7.2f}"
        )


if __name__ == "__main__":
    main()
