"""How well one searched action tosses into one slot: an upper mark for the learner.

    python benchmarks/search_oracle.py --slot 1 2 --search 300 --grasps 40

Random search over actions with a nominal grasp into an empty container's slot, then a
coordinate search around the best, then that one action tossed with random grasps.
"""

from __future__ import annotations

import argparse

import numpy as np

from sb3_toss.envs.robot import GraspState
from sb3_toss.envs.scene import World
from sb3_toss.envs.toss import execute_toss
from sb3_toss.envs.toss_env import ACTION_NVEC, action_to_angles, draw_grasp
from sb3_toss.objects import get_object


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--object", default="O1")
    parser.add_argument("--slot", type=int, nargs=2, default=(1, 2))
    parser.add_argument("--search", type=int, default=300, help="random actions tried")
    parser.add_argument("--grasps", type=int, default=40, help="random grasps for the best")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    obj = get_object(args.object)
    world = World(obj)
    rng = np.random.default_rng(args.seed)
    slot = tuple(args.slot)
    nominal = GraspState(0.0, 0.045, 0.0, obj.depth - 0.004)
    nvec = np.asarray(ACTION_NVEC)

    def score(action: np.ndarray, grasp: GraspState):
        world.reset()
        out = execute_toss(world, slot, grasp, *action_to_angles(action), {})
        # In the slot first, then close and with little tumbling.
        return (0 if out.in_slot else 1, out.distance + out.theta_roll / 1000), out

    best = min((score(a, nominal)[0], tuple(a)) for a in rng.integers(0, nvec, (args.search, 6)))
    action = np.array(best[1])
    for _ in range(2):
        for k in range(6):
            for step in (-1, 1):
                trial = action.copy()
                trial[k] = np.clip(trial[k] + step, 0, nvec[k] - 1)
                key = score(trial, nominal)[0]
                if key < best[0]:
                    best, action = (key, tuple(trial)), trial
    outs = [score(action, draw_grasp(obj, rng))[1] for _ in range(args.grasps)]
    world.close()
    print(f"best action {action.tolist()} for slot {slot} of {args.object}")
    print(
        f"with {args.grasps} random grasps: in slot {np.mean([o.in_slot for o in outs]):.2f}, "
        f"median distance {np.median([o.distance for o in outs]):.3f} m"
    )


if __name__ == "__main__":
    main()
