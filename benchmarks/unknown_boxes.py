"""
Unknown boxes in an empty container: where the nearest trained model is asked to toss.

An unknown box tosses with the model of the nearest trained box (U1 -> O1, U2 -> O2,
U3 -> O3). Each box's grid has its own pitch, so a (row, column) lies elsewhere in each. The
PT executor codes the target where it physically is, in the trained box's container
(``docs/design.md``, section 2). The baseline, run in the same process, codes it in the
unknown box's own container, as the executor did before: the model then reads it as one
of its own box's slots. Each box is tossed ``--per-slot`` times at every slot of the empty
grid with random grasps, the same grasps for both, and the share in slot is printed per row.

Usage::

    python benchmarks/unknown_boxes.py --models O1=report/seed0/runs/O1/model.zip \\
        O2=report/seed0/runs/O2/model.zip O3=report/seed0/runs/O3/model.zip --per-slot 10
"""

import argparse
import time

import numpy as np

from sb3_toss.envs.arrangement import Simulator, Tosser
from sb3_toss.envs.scene import Grid
from sb3_toss.envs.toss_env import (
    OBS_SHAPES,
    action_to_angles,
    draw_grasp,
    make_observation,
    observes_neighbours,
)
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object

CODINGS = ("trained box's container", "own container (before)")


class OwnFrameTosser(Tosser):
    """The executor as it was: the target coded in the tossed box's own container."""

    def angles(self, obj, grid: Grid, slot, grasp, occupancy=None):
        _, model = self.model_for(obj)
        paper_state = model.observation_space.shape == OBS_SHAPES["paper"]
        seen = occupancy if observes_neighbours(model) else None
        obs = make_observation(grasp, obj, grid, slot, paper_state, seen)
        action, _ = model.predict(obs, deterministic=True)
        return action_to_angles(np.asarray(action))


def per_row(sim: Simulator, obj, per_slot: int, seed: int) -> list[float]:
    """In-slot share per grid row of ``per_slot`` tosses at every slot."""
    rng = np.random.default_rng(seed)
    grid = sim.world.grid
    empty = np.zeros((grid.rows, grid.cols), dtype=bool)
    rows = []
    for r in range(grid.rows):
        hits = [
            sim.place(empty, (r, c), draw_grasp(obj, rng), "PT").in_slot
            for c in range(grid.cols)
            for _ in range(per_slot)
        ]
        rows.append(float(np.mean(hits)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--models", nargs="+", required=True, help="OBJ=PATH per trained box")
    parser.add_argument("--objects", nargs="+", default=["U1", "U2", "U3"])
    parser.add_argument("--per-slot", type=int, default=10, help="tosses per slot")
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    try:
        if args.per_slot < 1:
            raise UsageError(f"--per-slot {args.per_slot}: must be at least 1")
        paths = {}
        for item in args.models:
            name, sep, path = item.partition("=")
            if not sep or not path:
                raise UsageError(f"--models {item!r}: expected OBJ=PATH")
            paths[get_object(name).name] = path
        objects = [get_object(n) for n in args.objects]
        models = {name: load_toss_model(path) for name, path in paths.items()}
    except UsageError as err:
        parser.exit(2, f"unknown_boxes.py: {err}\n")
    tossers = {CODINGS[0]: Tosser(models), CODINGS[1]: OwnFrameTosser(models)}
    t0 = time.time()
    print(f"{'box':4} {'model':5} {'target coded in':24} {'all':>6}  rows 0-3 (0 nearest)")
    for obj in objects:
        for coding, tosser in tossers.items():
            sim = Simulator(obj, tosser, "hand")
            rows = per_row(sim, obj, args.per_slot, args.seed)
            sim.close()
            model = tosser.model_for(obj)[0]
            cells = " ".join(f"{100 * v:5.1f}" for v in rows)
            print(f"{obj.name:4} {model:5} {coding:24} {100 * np.mean(rows):5.1f}%  {cells}")
    print(f"({time.time() - t0:.0f} s, {args.per_slot} tosses per slot)")


if __name__ == "__main__":
    main()
