"""
Would the crowd playbook choose better with more scenes, or keyed on which sides of the slot
hold the boxes rather than on how many? For each (slot, C-pattern), every candidate the
playbook would consider (the model's own tosses and the steep lobs,
``sb3_toss.envs.playbook``) is tossed in the same ``--scenes`` scenes (the boxes beside the
slot on random sides, half the further slots filled, a fresh grasp per toss).

Printed: the success, on the second half of the scenes, of the candidate that succeeded most
often in the first ``k`` scenes (the playbook's choice with ``k`` scenes for every
candidate); and, with the scenes split into halves both ways, the held-out success of the
best candidate pooled over the side configurations (as the playbook keys it) against the
best per configuration (a playbook keyed on the sides), both scored per configuration on the
other half.

Usage::

    python benchmarks/playbook_sides.py report/seed0/runs/O1/model.zip --scenes 40
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.envs import playbook as pb
from sb3_toss.errors import UsageError
from sb3_toss.patterns import parse_cpattern, side_kinds

#: Slots and C-patterns: interior slots and slots along a wall, one or two boxes beside
COMBINATIONS = (
    "1,2:C2F1M1", "1,2:C3F1M2", "2,1:C2F1M1", "2,3:C3F1M2",
    "0,2:C3F2M1", "3,2:C3F2M1", "1,0:C3F2M1", "2,4:C4F2M2",
)  # fmt: skip


def toss_all(model: Path, cfg: dict, combos: list[str], scenes: int, seed: int) -> pd.DataFrame:
    """Every candidate of every combination in the same scenes: one row per toss."""
    env_kwargs = {"object_name": cfg.get("object_name", "O1"), "size_mm": cfg.get("size_mm")}
    env_kwargs["arm"] = cfg.get("arm", "hand")
    kwargs = pb.scene_kwargs(env_kwargs, episode_length=10**9)
    pb.init_worker(str(model), kwargs)
    env = pb.worker_env()
    rows = []
    try:
        for combo in combos:
            where, name = combo.split(":")
            slot = tuple(int(v) for v in where.split(","))
            candidates = pb.playbook_candidates(slot, name, seed, pb.CANDIDATES, pb.CANDIDATES)
            env.reset(seed=seed * 7919 + 10 * slot[0] + slot[1])
            for scene in range(scenes):
                env.reset(options={"slot": slot, "cpattern": name})
                kinds = side_kinds(env.task[1], *slot)
                sides = "".join({"box": "x", "wall": "w"}.get(k, ".") for k in kinds)
                for j, action in enumerate(candidates):
                    info = env.step(np.asarray(action))[4]
                    rows.append(
                        {"combo": combo, "scene": scene, "sides": sides, "cand": j}
                        | {"success": bool(info["success"])}
                    )
    finally:
        pb._close()
    return pd.DataFrame(rows)


def best(frame: pd.DataFrame) -> int:
    """The candidate that succeeded most often (ties: the first, as the playbook keeps)."""
    return int(
        frame.groupby("cand").success.mean().sort_values(ascending=False, kind="stable").index[0]
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", type=Path, help="a trained model .zip with a crowd playbook")
    parser.add_argument("--scenes", type=int, default=40, help="scenes per combination (even)")
    parser.add_argument("--combos", nargs="+", default=list(COMBINATIONS), help="row,col:CPATTERN")
    parser.add_argument("--seed", type=int, default=5)
    args = parser.parse_args()
    name = "playbook_sides.py"
    config = args.model.parent / "config.json"
    if not args.model.is_file() or not config.is_file():
        parser.exit(2, f"{name}: {args.model}: no such model, or no config.json beside it\n")
    if args.scenes < 4 or args.scenes % 2:
        parser.exit(2, f"{name}: --scenes {args.scenes}: must be even and at least 4\n")
    try:
        cfg = json.loads(config.read_text())
    except ValueError as exc:  # a corrupt config names itself
        parser.exit(2, f"{name}: {config}: {exc}\n")
    for combo in args.combos:
        try:
            where, pattern = combo.split(":")
            r, c = (int(v) for v in where.split(","))
            walls = side_kinds(np.zeros((4, 5), dtype=bool), r, c).count("wall")
            kind = parse_cpattern(pattern)
        except (ValueError, UsageError):
            parser.exit(2, f"{name}: --combos {combo!r}: expected row,col:CPATTERN in the grid\n")
        if kind.n_walls != walls or not kind.n_movable:
            parser.exit(
                2, f"{name}: --combos {combo}: impossible at that slot, or no box beside it\n"
            )
    th.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        frame = toss_all(args.model, cfg, args.combos, args.scenes, args.seed)
    except (ValueError, KeyError, OSError) as exc:  # a file that is no model: names it
        parser.exit(2, f"{name}: {exc}\n")
    half = args.scenes // 2
    print(f"{args.model}: {len(args.combos)} combinations, {args.scenes} scenes each")
    print(f"candidates per combination: {frame.groupby('combo').cand.nunique().mean():.0f}")
    test = frame[frame.scene >= half]
    for k in sorted({2, 5, 10, half} - {n for n in (5, 10) if n > half}):
        scores = []
        for _, g in frame.groupby("combo"):
            held = test[test.combo == g.combo.iloc[0]]
            for start in range(0, half - k + 1, k):
                chosen = best(g[(g.scene >= start) & (g.scene < start + k)])
                scores.append(held[held.cand == chosen].success.mean())
        print(f"chosen on {k:2d} scenes: {np.mean(scores):.1%} on the other {half}")
    per_candidate = test.groupby(["combo", "cand"]).success.mean()
    print(f"a candidate at random: {per_candidate.groupby('combo').mean().mean():.1%}")
    rows = []
    for combo, g in frame.groupby("combo"):
        for part in (0, 1):
            fit, held = g[g.scene % 2 == part], g[g.scene % 2 != part]
            pooled = best(fit)
            for sides, h in held.groupby("sides"):
                own = fit[fit.sides == sides]
                rate = h.groupby("cand").success.mean()
                keyed = best(own) if len(own) else pooled
                rows.append({"combo": combo, "n": h.scene.nunique(), "pooled": rate[pooled]})
                rows[-1]["keyed"] = rate[keyed]
    table = pd.DataFrame(rows)
    table["pooled_n"], table["keyed_n"] = table.pooled * table.n, table.keyed * table.n
    sums = table.groupby("combo")[["n", "pooled_n", "keyed_n"]].sum()
    print("held-out success, pooled over the sides / keyed on the sides:")
    for combo, r in sums.iterrows():
        print(f"  {combo:>12}: {r.pooled_n / r.n:6.1%} / {r.keyed_n / r.n:6.1%}")
    total = sums.sum()
    print(f"  all: {total.pooled_n / total.n:.1%} / {total.keyed_n / total.n:.1%}")
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
