"""
Gradient-update throughput of BranchingDQN against SB3's DQN with the same number of outputs.

BranchingDQN runs on MultiDiscrete([28, 22, 16, 21, 15, 18]) (the tossing action, 120 outputs),
DQN on Discrete(120); both have a [256, 256] torso, obs dim 6, batch size 64 and one thread.
BranchingDQN does more work per update (a double-Q online pass on the next observations and a
per-branch gather), so the goal is a ratio of at least 0.8.

Usage::

    python benchmarks/bdqn_throughput.py --steps 1000 --repeats 10
"""

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger

from sb3_toss.bdqn import BranchingDQN

TOSS_NVEC = (28, 22, 16, 21, 15, 18)
OBS_DIM = 6


class RandomEnv(gym.Env):
    """Random observations and rewards; only there to fill the replay buffer."""

    def __init__(self, action_space: spaces.Space) -> None:
        self.action_space = action_space
        self.observation_space = spaces.Box(-1.0, 1.0, (OBS_DIM,), np.float32)
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._t = 0
        return self.observation_space.sample(), {}

    def step(self, action):
        self._t += 1
        obs = self.np_random.uniform(-1.0, 1.0, OBS_DIM).astype(np.float32)
        return obs, float(self.np_random.random()), self._t >= 10, False, {}


def make_model(kind: str, fill: int, batch_size: int) -> BaseAlgorithm:
    common = dict(
        learning_rate=1e-3,
        batch_size=batch_size,
        buffer_size=fill + 10,
        # Larger than the fill run, so learn() only collects and never trains.
        learning_starts=fill + 1,
        policy_kwargs=dict(net_arch=[256, 256]),
        seed=0,
        device="cpu",
    )
    if kind == "BranchingDQN":
        model = BranchingDQN("MlpPolicy", RandomEnv(spaces.MultiDiscrete(TOSS_NVEC)), **common)
    else:
        model = DQN("MlpPolicy", RandomEnv(spaces.Discrete(sum(TOSS_NVEC))), **common)
    model.learn(fill)
    # learn() left its logger behind; a silent one keeps train()'s record() calls cheap.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def time_train(model: BaseAlgorithm, steps: int, batch_size: int) -> tuple[float, float]:
    """Gradient steps per second of CPU time and of wall-clock time."""
    # CPU time is the headline number: with one thread it barely moves when other processes
    # compete for the cores, whereas wall-clock time does.
    cpu, wall = time.process_time(), time.perf_counter()
    model.train(gradient_steps=steps, batch_size=batch_size)
    return steps / (time.process_time() - cpu), steps / (time.perf_counter() - wall)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[1])
    parser.add_argument("--steps", type=int, default=1000, help="gradient steps per timing")
    parser.add_argument("--repeats", type=int, default=10, help="timings per algorithm")
    parser.add_argument("--warmup", type=int, default=200, help="untimed gradient steps")
    parser.add_argument("--fill", type=int, default=5000, help="transitions in the buffer")
    parser.add_argument("--batch-size", type=int, default=64)
    parser.add_argument(
        "--no-flush-denormal",
        action="store_true",
        help="keep denormal floats (by default they are flushed to zero, see below)",
    )
    args = parser.parse_args()

    th.set_num_threads(1)
    # Adam's second-moment estimates of rarely-hit output units decay into the denormal range,
    # where sqrt/div get many times slower on x86. That hits DQN's 120 sparse outputs more than
    # the branches (every branch is updated on every sample) and grows with the run, so it would
    # turn the ratio into a measure of denormal luck rather than of the algorithms.
    flushed = False if args.no_flush_denormal else th.set_flush_denormal(True)
    models = {
        "DQN": make_model("DQN", args.fill, args.batch_size),
        "BranchingDQN": make_model("BranchingDQN", args.fill, args.batch_size),
    }
    for model in models.values():
        model.train(gradient_steps=args.warmup, batch_size=args.batch_size)

    cpu_rates: dict[str, list[float]] = {name: [] for name in models}
    wall_rates: dict[str, list[float]] = {name: [] for name in models}
    # Interleaved, so drift in machine load hits both algorithms alike.
    for _ in range(args.repeats):
        for name, model in models.items():
            cpu_rate, wall_rate = time_train(model, args.steps, args.batch_size)
            cpu_rates[name].append(cpu_rate)
            wall_rates[name].append(wall_rate)

    cpu = {name: statistics.median(r) for name, r in cpu_rates.items()}
    wall = {name: statistics.median(r) for name, r in wall_rates.items()}
    print(
        f"torch {th.__version__}, threads={th.get_num_threads()}, batch={args.batch_size}, "
        f"flush_denormal={flushed}, {args.repeats} x {args.steps} gradient steps, medians"
    )
    spaces_text = {
        "DQN": f"Discrete({sum(TOSS_NVEC)})",
        "BranchingDQN": f"MultiDiscrete({list(TOSS_NVEC)})",
    }
    print(f"{'algorithm':<14}{'action space':<40}{'steps/s cpu':>12}{'steps/s wall':>13}")
    for name in models:
        print(f"{name:<14}{spaces_text[name]:<40}{cpu[name]:>12.1f}{wall[name]:>13.1f}")
    ratio = cpu["BranchingDQN"] / cpu["DQN"]
    wall_ratio = wall["BranchingDQN"] / wall["DQN"]
    verdict = "ok" if ratio >= 0.8 else "BELOW GOAL"
    print(
        f"ratio BranchingDQN / DQN: {ratio:.3f} cpu, {wall_ratio:.3f} wall (goal >= 0.8: {verdict})"
    )


if __name__ == "__main__":
    main()
