"""
How many starts does the training search need? The greedy tosses a trained landing critic's
training-time search makes (the screened search of ``deterministic=False`` without the
exploration) with ``--sizes`` starts, each tossed in physics in the same scene with the same
grasp (paired: a fresh scene per toss, a random slot of the open container), and the share
that succeeded, with each size's paired difference against the first size.

Usage::

    python benchmarks/search_size.py report/seed0/runs/O1/model.zip --tosses 400
"""

import argparse
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", help="a Toss-v0 landing-critic model (.zip)")
    parser.add_argument("--object", default=None, help="its box (default: its run's config)")
    parser.add_argument("--tosses", type=int, default=400, help="scenes, one toss per size")
    parser.add_argument("--sizes", type=int, nargs="+", default=[2048, 1024, 512])
    parser.add_argument("--seed", type=int, default=1000)
    parser.add_argument("--threads", type=int, default=2, help="torch threads (2)")
    args = parser.parse_args()
    if args.tosses < 2:
        parser.error(f"--tosses {args.tosses}: need at least 2")
    if min(args.sizes) < 1:
        parser.error(f"--sizes {min(args.sizes)}: need at least 1 start")
    if args.threads < 1:
        parser.error(f"--threads {args.threads}: need at least 1")
    try:
        model = load_toss_model(args.model)
    except UsageError as exc:
        parser.error(str(exc))
    q_net = model.q_net
    if q_net.head != "critic" or q_net.landing is None:
        parser.error(f"{args.model}: not a landing critic")
    config = Path(args.model).parent / "config.json"
    run = json.loads(config.read_text()) if config.exists() else {}
    obj = args.object or run.get("object_name", "O1")
    th.set_num_threads(args.threads)
    env = gym.make(
        "sb3_toss/Toss-v0",
        object_name=obj,
        neighbours=False,
        observe_neighbours=model.observation_space.shape[0] > 6,
        arm=run.get("arm", "hand"),
    ).unwrapped
    wins = {n: [] for n in args.sizes}
    for i in range(args.tosses):
        obs, _ = env.reset(seed=args.seed + i)
        for n in args.sizes:
            th.manual_seed(i)  # the same draw of starts for every size, as far as it goes
            with th.no_grad():
                bins = q_net.critic_greedy(th.as_tensor(obs[None]), candidates=n, acting=False)
            env.reset(seed=args.seed + i)  # the same scene and grasp again
            info = env.step((bins + q_net.action_start)[0].numpy())[4]
            wins[n].append(float(info["success"]))
    env.close()
    first = np.array(wins[args.sizes[0]])
    print(f"{obj}, {args.tosses} scenes of the open container, the training search's choice")
    for n in args.sizes:
        w = np.array(wins[n])
        d = w - first
        spread = d.std(ddof=1) / np.sqrt(len(d))
        print(
            f"{n:>6} starts: success {w.mean():.1%}; "
            f"{d.mean():+.1%} +- {spread:.1%} against {args.sizes[0]}"
        )


if __name__ == "__main__":
    main()
