"""
How far can a chooser among the landing critic's proposals go among boxes?

Two measurements behind the README's "What falls short":

- ``--repeat``: ``crowd_offline.py``'s test tosses (the critic's K best aimed actions, each
  tossed once in each of pt-table's scenes) are tossed again: as they were, with every box
  around the slot displaced by up to 2 mm and turned by up to 1 degree, and with the grasp
  moved by up to 1 mm. If a toss that landed among the boxes lands again, the best of the K
  (``crowd_offline.py``'s oracle) is a target a chooser could learn, not luck. A toss
  tossed again as it was must end the same (the simulator keeps no history); the action
  that landed most often in the two perturbed repeats, scored by the first toss, says what
  a chooser that knew which actions land would reach.
- ``--touch-pick``: a touch-pick model (``crowd={"pick": "touch"}``) chooses among its
  critic's ``k`` best for several ``k``, in pt-table's scenes and as pt-table scores them.

Usage::

    python benchmarks/crowd_ceiling.py runs/O1/model.zip --object O1 --cache runs/crowd \\
        --repeat [--touch-pick runs/O1_pick/model.zip --ks 32 512 2048 --trials 90]
"""

import time

import numpy as np
import torch as th
from crowd_offline import rates, tossed
from crowded_scenes import scene_inputs, scene_parser

from sb3_toss.commands.pt_table import PT_TABLE_SEED
from sb3_toss.envs.arrangement import Simulator, Tosser, evaluation_set
from sb3_toss.envs.robot import GraspState
from sb3_toss.envs.scene import World
from sb3_toss.envs.toss import execute_toss
from sb3_toss.envs.toss_env import action_to_angles
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.patterns import ALL_CPATTERNS, paper_table, spearman

#: How each repeat differs from the first toss: the boxes around the slot displaced (m) and
#: turned (rad) uniformly up to these, or the grasp's position on the box moved (m)
BOX_SHIFT, BOX_TURN, GRASP_SHIFT = 0.002, np.radians(1.0), 0.001
REPEATS = ("as tossed", "boxes displaced", "grasp moved")


def repeat(model, obj, data: dict[str, np.ndarray], scenes: int, seed: int) -> dict:
    """Each toss of ``data`` tossed again once per kind of :data:`REPEATS`: in slot or not."""
    start = np.asarray(model.q_net.action_start)
    envs = list(evaluation_set(obj, scenes, seed))
    world = World(obj, arm="hand")
    rng = np.random.default_rng(seed)
    again: dict[str, list[bool]] = {kind: [] for kind in REPEATS}
    for scene, bins in zip(data["scene"], data["bins"], strict=True):
        env = envs[int(scene)]
        angles = action_to_angles(bins + start)
        for kind in REPEATS:
            neighbours = world.reset(env.occupancy)
            grasp = env.grasp_for(obj, 0)
            if kind == "boxes displaced":
                for body in neighbours.values():
                    position, _ = world.sim.pose(body)
                    position[:2] += rng.uniform(-BOX_SHIFT, BOX_SHIFT, 2)
                    turn = world.sim.quaternion((0.0, 0.0, rng.uniform(-BOX_TURN, BOX_TURN)))
                    world.sim.set_pose(body, position, turn)
                    world.sim.keep_awake(body)
            elif kind == "grasp moved":
                dx, dz = rng.uniform(-GRASP_SHIFT, GRASP_SHIFT, 2)
                grasp = GraspState(
                    grasp.horizontal + dx, grasp.vertical + dz, grasp.angle, grasp.width
                )
            out = execute_toss(world, env.slot, grasp, *angles, neighbours)
            again[kind].append(bool(out.in_slot))
    world.close()
    return {kind: np.array(v) for kind, v in again.items()}


def held_out_best(data: dict[str, np.ndarray], landings: np.ndarray) -> float:
    """In slot (mean over the C-patterns) when each scene tosses the action that landed most
    often in the repeats (``landings``, first in the critic's order among equals), scored by
    the first toss: a chooser that knows which actions land, without the first toss's luck."""
    return float(np.mean(list(rates(data, landings * 1000.0 - data["rank"]).values())))


def touch_pick_table(model, obj, ks: list[int], trials: int, seed: int) -> None:
    """Table I of a touch-pick model with each of ``ks`` proposals, as pt-table measures it."""
    paper = paper_table()
    measured = [p for p in ALL_CPATTERNS if paper[p] is not None]
    envs = evaluation_set(obj, per_pattern=trials, seed=PT_TABLE_SEED + seed)
    sim = Simulator(obj, Tosser({obj.name: model}), "hand")
    print(f"touch pick, Table I over {trials} tosses per C-pattern:")
    for k in ks:
        model.q_net.crowd["k"] = k
        began = time.perf_counter()
        hits: dict[str, list[bool]] = {p.name: [] for p in ALL_CPATTERNS}
        for env in envs:
            hits[env.cpattern.name].append(bool(sim(env, "PT", 0).in_slot))
        rates = {name: 100.0 * np.mean(v) for name, v in hits.items()}
        rho = spearman([rates[p.name] for p in measured], [paper[p] for p in measured])
        row = " ".join(f"{rates[p.name]:.0f}" for p in ALL_CPATTERNS)
        took = time.perf_counter() - began
        mean = np.mean(list(rates.values()))
        print(f"  k={k:5d}: mean {mean:.1f}%, Spearman {rho:.2f}  ({row}; {took:.0f} s)")
    sim.close()


def main() -> None:
    parser = scene_parser(__doc__, "a Toss-v0 landing-critic model (.zip)", [])
    parser.add_argument("--test-scenes", type=int, default=20, help="per C-pattern")
    parser.add_argument("--k", type=int, default=32, help="the critic's best actions per scene")
    parser.add_argument("--cache", help="crowd_offline.py's folder of tossed data")
    parser.add_argument("--repeat", action="store_true", help="toss the test tosses again")
    parser.add_argument("--touch-pick", metavar="ZIP", help="a crowd={'pick': 'touch'} model")
    parser.add_argument("--ks", type=int, nargs="+", default=[32, 512, 2048])
    parser.add_argument("--trials", type=int, default=90, help="tosses per C-pattern")
    args = parser.parse_args()
    if min(args.test_scenes, args.k, args.trials, *args.ks) < 1:
        parser.error("--test-scenes, --k, --trials and --ks must be at least 1")
    if not (args.repeat or args.touch_pick):
        parser.error("nothing to measure: give --repeat, --touch-pick or both")
    _, obj, model = scene_inputs(parser, args)
    if getattr(model.q_net, "landing", None) is None or model.observation_space.shape == (4,):
        parser.error(f"{args.model}: not a target-conditioned landing critic")
    picker = None
    if args.touch_pick:
        try:
            picker = load_toss_model(args.touch_pick)
        except UsageError as exc:
            parser.error(str(exc))
        if (getattr(picker.q_net, "crowd", None) or {}).get("pick") != "touch":
            parser.error(f"{args.touch_pick}: not a model with crowd={{'pick': 'touch'}}")
    th.set_num_threads(1)
    if args.repeat:
        seed = PT_TABLE_SEED + args.seed
        data = tossed(args.model, model, obj, "test", args.test_scenes, seed, args.k, args.cache)
        again = repeat(model, obj, data, args.test_scenes, seed)
        first = data["in_slot"]
        print(f"{len(first)} tosses, {first.mean():.1%} in slot the first time")
        for kind, hits in again.items():
            print(
                f"  {kind:16s}: the same outcome {np.mean(hits == first):.1%}; a landed toss "
                f"lands again {hits[first].mean():.1%}, a missed one {hits[~first].mean():.1%}"
            )
        # The unchanged repeat is the first toss again, bit for bit: only the perturbed
        # ones say which actions land without the first toss's luck.
        perturbed = REPEATS[1:]
        landings = sum(again[kind].astype(int) for kind in perturbed)
        print(
            f"the action that landed most often in the {len(perturbed)} perturbed repeats, "
            f"scored by the first toss: {held_out_best(data, landings):.1%} in slot (the best "
            f"of {args.k} by the first toss itself: {held_out_best(data, first.astype(int)):.1%})"
        )
    if picker is not None:
        touch_pick_table(picker, obj, args.ks, args.trials, args.seed)


if __name__ == "__main__":
    main()
