"""
Where the open container is hard, and whether the critic knows it: per slot, the heading of
the swing plane against the container's rows, the greedy tosses' share in slot, the critic's
own predicted success of its toss, the share whose release failed (slipped, not tossed
forward, or at rest beside the stopped gripper: "did not leave the gripper"), how far the
box rolled and its rest across the plane.

The swing plane passes the UR5e's shoulder offset (0.1333 m) beside the base axis, so it
heads along the rows only where a slot lies that far to one side of the base: the plane
turns away from the rows by 39-49 degrees (by box) at the nearest row's column 0. The box is
held square to the container whatever the heading, so an oblique toss arrives moving
partly sideways. Greedy tosses with random grasps, no neighbouring boxes, as
``toss_accuracy.py``; a landing critic's prediction is its ensemble's mean probability.

Usage::

    python benchmarks/slot_heading.py report/seed0/runs/O1/model.zip --per-slot 20
"""

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.envs.toss_env import TossEnv, observes_neighbours
from sb3_toss.models import load_toss_model
from sb3_toss.patterns import classify_slot


def predicted_success(model: Any, obs: np.ndarray, action: np.ndarray) -> float:
    """A landing critic's probability that ``action`` lands in the slot (NaN for others)."""
    net = model.q_net
    if getattr(net, "landing", None) is None:
        return float("nan")
    with th.no_grad():
        o = th.as_tensor(obs[None], dtype=th.float32)
        index = th.as_tensor(np.asarray(action)[None] - np.asarray(net.action_start))
        return float(net.critic_values(o, index).item())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", type=Path, help="a target-conditioned model .zip")
    parser.add_argument("--per-slot", type=int, default=20, help="tosses per slot")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    config = args.model.parent / "config.json"
    if not args.model.is_file() or not config.is_file():
        parser.exit(
            2, f"slot_heading.py: {args.model}: no such model, or no config.json beside it\n"
        )
    if args.per_slot < 1:
        parser.exit(2, f"slot_heading.py: --per-slot {args.per_slot}: must be at least 1\n")
    th.set_num_threads(1)
    try:
        cfg = json.loads(config.read_text())
    except ValueError as exc:
        parser.exit(2, f"slot_heading.py: {config}: {exc}\n")
    try:
        model = load_toss_model(args.model)  # nothing in the file is unpickled
    except (ValueError, KeyError, OSError) as exc:  # a file that is no model: names it
        parser.exit(2, f"slot_heading.py: {exc}\n")
    if cfg.get("paper_state"):
        parser.exit(2, f"slot_heading.py: {args.model} observes the paper's state: one slot\n")
    env = TossEnv(
        object_name=cfg.get("object_name", "O1"),
        size_mm=cfg.get("size_mm"),  # a custom box's run: its size, not the name
        arm=cfg.get("arm", "hand"),
        neighbours=False,
        observe_neighbours=observes_neighbours(model),
    )
    env.reset(seed=args.seed)
    grid, arm = env.world.grid, env.world.arm
    t0 = time.perf_counter()
    print(f"{args.model}: {env.obj.name}, {args.per_slot} greedy tosses per slot")
    print("slot    pattern  heading  in slot  predicted  failed  roll median  |across| median")
    rows = []
    for r in range(grid.rows):
        for c in range(grid.cols):
            name = classify_slot(np.zeros((grid.rows, grid.cols), dtype=bool), r, c).name
            d = arm.toss_direction(arm.aim(grid.slot_center(r, c)))
            heading = float(np.degrees(np.arctan2(d[1], d[0])))
            tosses = []
            for _ in range(args.per_slot):
                obs, _ = env.reset(options={"slot": (r, c), "cpattern": name})
                action, _ = model.predict(obs, deterministic=True)
                p = predicted_success(model, obs, action)
                info = env.step(action)[4]
                tosses.append(
                    (
                        *(info["released"], info["in_slot"], p),
                        *(info["theta_roll"], info["dy_signed"], bool(info["failure"])),
                    )
                )
            x = np.asarray(tosses, dtype=float)
            out = x[x[:, 0] == 1]
            # Roll and rest of the released tosses; none released: no figure.
            roll, across = (
                (np.median(out[:, 3]), np.median(np.abs(out[:, 4]))) if len(out) else (np.nan,) * 2
            )
            rows.append((r, heading, x[:, 1].mean(), x[:, 2].mean()))
            print(
                f"({r}, {c})  {name}  {heading:6.1f}  {x[:, 1].mean():7.0%}  {x[:, 2].mean():9.2f}"
                f"  {x[:, 5].mean():6.0%}"
                f"  {roll:9.0f} deg  {across:10.3f} m"
            )
    a = np.asarray(rows)
    for r in range(grid.rows):
        sel = a[a[:, 0] == r]
        print(f"row {r}: in slot {sel[:, 2].mean():.0%}, predicted {sel[:, 3].mean():.2f}")
    corr = np.corrcoef(np.abs(a[:, 1]), a[:, 2])[0, 1]
    print(f"correlation of |heading| with the share in slot over the slots: {corr:.2f}")
    print(f"({time.perf_counter() - t0:.0f} s)")
    env.close()


if __name__ == "__main__":
    main()
