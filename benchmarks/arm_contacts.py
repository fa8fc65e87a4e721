"""
What the full arm touches during random tosses: the measurement behind the fast toss.

The fast toss (``Toss-v0(arm="hand")``) keeps only the gripper (housing and fingers) and a
static stand-in for the arm's base. This census runs the full arm (``arm="full"``) and, after
every physics step, lists the arm's contacts: which arm link touches which body, while the
box is held or after release. The arm's link indices: -1 base, 0-5 the six links after
joints 1-6, 6 the flange, 7 the gripper housing, 8 and 9 the fingers, 10 the grasp point.

Usage::

    python benchmarks/arm_contacts.py --tosses 1000 --object O1 --seed 3
"""

import argparse
from collections import Counter, defaultdict

import gymnasium as gym

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.objects import get_object

LINK_NAMES = {
    -1: "base",
    0: "shoulder",
    1: "upper arm",
    2: "forearm",
    3: "wrist 1",
    4: "wrist 2",
    5: "wrist 3",
    6: "flange",
    7: "housing",
    8: "finger",
    9: "finger",
    10: "grasp",
}


def census(object_name: str, tosses: int, seed: int) -> tuple[Counter, dict]:
    """(phase, arm link, what it touched) -> steps, and -> the tosses it happened in."""
    env = gym.make("sb3_toss/Toss-v0", object_name=object_name, arm="full")
    world = env.unwrapped.world
    sim, arm = world.sim, world.arm
    names = {world.floor: "floor", world.shelf: "shelf", world.held_box: "box", world.flyer: "box"}
    names[world.pedestal] = "pedestal"
    names.update({b: "wall" for b in world.wall_ids})
    names.update({b: "neighbour" for b in world.slot_boxes})
    steps: Counter = Counter()
    where: dict = defaultdict(set)
    toss = 0

    def look() -> None:
        phase = "held" if arm.held is not None else "released"
        for link, other, _ in sim.contact_links(arm.body):
            key = (phase, link, names.get(other, f"body {other}"))
            steps[key] += 1
            where[key].add(toss)

    sim.on_step = look
    try:
        env.reset(seed=seed)
        env.action_space.seed(seed)
        for toss in range(tosses):  # noqa: B007  (read by look())
            *_, truncated, _ = env.step(env.action_space.sample())
            if truncated:
                env.reset()
    finally:
        env.close()
    return steps, where


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=1000, help="tosses (default 1000)")
    parser.add_argument("--object", default="O1", help="O1-O3 or U1-U3 (default O1)")
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    if args.tosses < 1:
        parser.error(f"--tosses {args.tosses}: must be at least 1")
    try:
        get_object(args.object)  # a bad name fails here, before anything runs
    except ValueError as exc:
        parser.error(str(exc))

    steps, where = census(args.object, args.tosses, args.seed)
    print(f"Full-arm contacts over {args.tosses} random tosses of {args.object}, seed {args.seed}")
    print()
    print(f"{'box':<9} {'arm link':<13} {'touches':<10} {'steps':>7} {'tosses':>7}")
    for key in sorted(steps, key=lambda k: (k[0], k[1], k[2])):
        phase, link, other = key
        label = f"{link} {LINK_NAMES.get(link, 'link')}"
        print(f"{phase:<9} {label:<13} {other:<10} {steps[key]:7d} {len(where[key]):7d}")


if __name__ == "__main__":
    main()
