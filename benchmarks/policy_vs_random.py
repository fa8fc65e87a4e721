"""A trained toss model against random actions on the same targets and grasps.

    python benchmarks/policy_vs_random.py --model runs/O1-seed0/model.zip --tosses 300

Both run on identical scenes (same env seed): mean reward per toss, landing success (the
box upright in its slot) and median landing distance.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch as th


def run(
    model_path: str | None, object_name: str, tosses: int, seed: int, paper_state: bool
) -> dict[str, float]:
    from sb3_toss import BranchingDQN
    from sb3_toss.envs.toss_env import TossEnv

    model = BranchingDQN.load(model_path, device="cpu") if model_path else None
    env = TossEnv(object_name=object_name, paper_state=paper_state)
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    rewards, in_slot, dist = [], [], []
    try:
        for _ in range(tosses):
            if model is None:
                action = env.action_space.sample()
            else:
                action, _ = model.predict(obs, deterministic=True)
            obs, reward, _, truncated, info = env.step(action)
            rewards.append(reward)
            in_slot.append(info["in_slot"])
            dist.append(info["distance"])
            if truncated:
                obs, _ = env.reset()
    finally:
        env.close()
    return {
        "mean reward": float(np.mean(rewards)),
        "in slot": float(np.mean(in_slot)),
        "median distance [m]": float(np.median(dist)),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", required=True, help="BranchingDQN .zip trained on Toss-v0")
    parser.add_argument("--object", default="O1")
    parser.add_argument("--tosses", type=int, default=300)
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    th.set_num_threads(1)
    from sb3_toss import BranchingDQN

    # A model trained with paper_state=True sees 4 values and tosses at one fixed slot.
    paper_state = BranchingDQN.load(args.model, device="cpu").observation_space.shape == (4,)
    learned = run(args.model, args.object, args.tosses, args.seed, paper_state)
    random = run(None, args.object, args.tosses, args.seed, paper_state)
    target = "one fixed slot (paper_state)" if paper_state else "random slots"
    print(f"{args.tosses} tosses of {args.object} at {target}, env seed {args.seed}")
    print(f"{'':22} {'learned':>9} {'random':>9}")
    for key in learned:
        print(f"{key:22} {learned[key]:9.3f} {random[key]:9.3f}")


if __name__ == "__main__":
    main()
