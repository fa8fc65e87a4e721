"""
Which tosses that land in the open container also land among boxes? A training run's
crowd-stage tosses (each one's slot, grasp and action, and whether it succeeded among the
boxes it met) are tossed again with the same grasp in the open container. Among those that
land there too, printed: their success among boxes by where the box first touched down along
the swing plane (the first path sample with its lowest point within 12 mm of the shelf), by
how far it then slid, and, within each row of the grid, by the ballistic landing's error and
the release speed along the plane (both from the action alone, ``envs/ballistic.py``). Only
the C-patterns in which at least a tenth of those tosses succeeded are counted.

With ``--slow``, the run's playbook is rebuilt for each given ``lam`` (0 rebuilds it as
training did), its candidates chosen by a search that ranks the critic's proposals among
boxes by their value less ``lam`` times the release speed along the plane (m/s), and each
book is scored on the same scenes: 12 C-patterns among boxes (half the further slots
filled) and every slot of the open container. One process; a rebuild takes some minutes.

Usage::

    python benchmarks/crowd_softness.py report/seed0/runs/O1
    python benchmarks/crowd_softness.py report/seed0/runs/O1 --slow 0 0.1 --trials 30
"""

import argparse
import json
import math
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
import sb3_toss.models
from sb3_toss.accuracy import slot_accuracy
from sb3_toss.envs.ballistic import FEATURES, TossFeatures, toss_features
from sb3_toss.envs.robot import GraspState, plane_distance
from sb3_toss.envs.scene import ARM_BASE_XY, SHELF_HEIGHT
from sb3_toss.envs.toss import execute_toss, lowest_point
from sb3_toss.envs.toss_env import TossEnv, action_to_angles
from sb3_toss.patterns import ALL_CPATTERNS

#: Lowest point this close to the shelf's top: the box has touched down
TOUCHDOWN = 0.012
LAND, SPEED = FEATURES.index("land_s"), FEATURES.index("speed_s")
#: Whether :func:`slow_search`'s ranking acts (among boxes) or the critic's own (the open container)
SLOW = {"on": False}


def touchdown_along(world: Any, path: list[tuple[tuple, tuple]], slot: tuple[int, int]) -> float:
    """Where a tossed box first touched down (the first ``path`` sample with its lowest point
    within :data:`TOUCHDOWN` of the shelf), along the swing plane from ``slot``'s centre
    (m, beyond positive); NaN if it never did."""
    centre = world.grid.slot_center(*slot)
    direction = world.arm.toss_direction(world.arm.aim(centre))
    for pos, orn in path:
        if lowest_point(world.sim, world.obj, np.asarray(pos), np.asarray(orn)) < (
            SHELF_HEIGHT + TOUCHDOWN
        ):
            return float((np.asarray(pos[:2]) - centre) @ direction)
    return float("nan")


def logged_toss(toss: Any) -> tuple[tuple[int, int], GraspState]:
    """The slot and grasp of one ``rewards.csv`` row (a pandas ``itertuples`` row)."""
    slot = tuple(int(v) for v in toss.slot.split("-"))
    grasp = GraspState(
        toss.grasp_horizontal,
        toss.grasp_vertical,
        math.radians(toss.grasp_angle),  # logged in degrees
        toss.grasp_width,
    )
    return slot, grasp


def retoss(run: Path, cfg: dict, n: int | None) -> pd.DataFrame:
    """The run's first ``n`` crowd-stage tosses again, each alone in the open container."""
    log = pd.read_csv(run / "rewards.csv", low_memory=False)
    log = log[log.stage == "crowd"]
    if n is not None:
        log = log.head(n)
    env = TossEnv(
        object_name=cfg.get("object_name", "O1"),
        size_mm=cfg.get("size_mm"),
        arm=cfg.get("arm", "hand"),
        neighbours=False,
    )
    env.reset(seed=0)
    world = env.world
    grid = world.grid
    empty = np.zeros((grid.rows, grid.cols), dtype=bool)
    actions = log[[f"a{i}" for i in range(6)]].to_numpy()
    features = toss_features(actions.copy())
    rows = []
    for toss, bins, feat in zip(log.itertuples(), actions, features, strict=True):
        slot, grasp = logged_toss(toss)
        path: list[tuple[tuple, tuple]] = []
        neighbours = world.reset(empty)
        out = execute_toss(world, slot, grasp, *action_to_angles(bins), neighbours, path=path)
        centre = grid.slot_center(*slot)
        rows.append(
            {
                "row": slot[0],
                "cpattern": toss.cpattern,
                "crowd": str(toss.success) == "True",  # read as text, whatever the dtype
                "open": bool(out.in_slot),
                "touchdown": touchdown_along(world, path, slot),
                "rest": out.dx_signed,
                "ballistic_error": float(feat[LAND]) - plane_distance(centre, ARM_BASE_XY),
                "speed": float(feat[SPEED]),
            }
        )
    env.close()
    return pd.DataFrame(rows)


def share_by(frame: pd.DataFrame, column: str, edges_cm: list[float]) -> str:
    """Success among boxes (share and count) per bin of ``column`` (m), as a table."""
    bins = pd.cut(frame[column] * 100, edges_cm)
    table = frame.groupby(bins, observed=True).crowd.agg(["count", "mean"])
    return "\n".join(
        f"  {str(b):>14} cm: {r['mean']:6.1%} of {int(r['count'])}" for b, r in table.iterrows()
    )


def report(frame: pd.DataFrame) -> None:
    landed = frame[frame.open]
    rates = landed.groupby("cpattern").crowd.mean()
    kept = rates[rates >= 0.1].index
    print(
        f"{len(frame)} crowd tosses: {frame.crowd.mean():.1%} succeeded among boxes; again in "
        f"the open container {frame.open.mean():.1%} land in slot, of which "
        f"{landed.crowd.mean():.1%} had succeeded among boxes"
    )
    print(f"C-patterns counted (>= 10% of the open landers succeed there): {', '.join(kept)}")
    landed = landed[landed.cpattern.isin(kept)].copy()
    print("success among boxes by first touchdown along the plane, from the slot's centre:")
    print(share_by(landed, "touchdown", [-60, -8, -5, -3, 0, 3, 6, 60]))
    landed["slide"] = landed.rest - landed.touchdown
    print("by the slide after touchdown (rest less touchdown, along the plane):")
    print(share_by(landed, "slide", [-60, 0, 2, 4, 6, 9, 60]))
    for column, name in (
        ("ballistic_error", "ballistic landing error"),
        ("speed", "release speed"),
    ):
        third = landed.groupby("row")[column].transform(
            lambda s: pd.qcut(s, 3, labels=False, duplicates="drop")  # a row of few values
        )
        table = landed.groupby(["row", third]).crowd.mean().unstack()
        print(f"by the {name} along the plane, in thirds within each row (low / mid / high):")
        for r, values in table.iterrows():
            print(f"  row {r}: " + " / ".join(f"{v:6.1%}" for v in values))


def reranked(model: Any, adjust: Callable[[th.Tensor, th.Tensor, th.Tensor], th.Tensor]) -> Any:
    """``model`` whose critic ranks actions among boxes (while ``SLOW["on"]``) by
    ``adjust(value, features, indices)`` instead of its value (the open container, and every
    critic's own value, as before)."""
    critic = model.q_net._critic

    def ranked(feats: th.Tensor, indices: th.Tensor, each: bool = False, first: bool = False):
        value = critic(feats, indices, each=each, first=first)
        if each or not SLOW["on"]:
            return value
        return adjust(value, feats, indices)

    model.q_net._critic = ranked  # this process only: the playbook is built here, in one process
    return model


def slow_search(model: Any, lam: float) -> Any:
    """``model`` whose critic ranks actions among boxes by value less ``lam`` x release speed."""
    features = TossFeatures(scaled=False)
    return reranked(
        model, lambda value, _, indices: value - lam * features(indices)[..., SPEED].clamp(min=0.0)
    )


def crowd_scores(model: Any, kwargs: dict, trials: int) -> dict[str, float]:
    """The model's success among boxes per C-pattern, ``trials`` scenes each (half the
    further slots filled, fixed seeds: the same scenes and grasps for every model)."""
    env = TossEnv(**kwargs, neighbours=True, fill=0.5, observe_neighbours=True)
    crowd = {}
    for i, pattern in enumerate(ALL_CPATTERNS):
        hits = []
        for k in range(trials):
            obs, _ = env.reset(seed=50_000 + 1000 * i + k, options={"cpattern": pattern.name})
            hits.append(bool(env.step(model.predict(obs, deterministic=True)[0])[4]["success"]))
        crowd[pattern.name] = float(np.mean(hits))
    env.close()
    return crowd


def run_kwargs(cfg: dict) -> dict:
    """``TossEnv`` arguments of a run's box and arm."""
    return {
        "object_name": cfg.get("object_name", "O1"),
        "size_mm": cfg.get("size_mm"),
        "arm": cfg.get("arm", "hand"),
    }


def score_books(
    run: Path, cfg: dict, wrappers: dict[str, Callable[[Any], Any]], trials: int, per_slot: int
) -> None:
    """Rebuild the run's playbook once per ``wrappers`` entry (label: a function that changes
    a loaded model's search among boxes, while ``SLOW["on"]``) and score each book among boxes
    and in the open container (there with the critic's own search)."""
    from sb3_toss.envs.playbook import ROUNDS, build_playbook, scaled

    crowd_tosses = int((pd.read_csv(run / "rewards.csv", usecols=["stage"]).stage == "crowd").sum())
    candidates, rounds = scaled(crowd_tosses, ROUNDS)
    kwargs = run_kwargs(cfg)
    load = sb3_toss.models.load_toss_model
    for label, wrap in wrappers.items():
        # The playbook's worker loads the model by this name: it gets the changed search too.
        sb3_toss.models.load_toss_model = lambda *a, wrap=wrap, **k: wrap(load(*a, **k))
        t0 = time.perf_counter()
        SLOW["on"] = True
        book, _ = build_playbook(
            str(run / "model.zip"),
            kwargs,
            cfg["seed"],
            1,
            rounds=rounds,
            candidates=candidates,
            lobs=candidates,
            diagonal=True,
            model_candidate=True,
            ranked=cfg.get("playbook_ranked", True),
        )
        built = time.perf_counter() - t0
        model = sb3_toss.models.load_toss_model(run / "model.zip")
        same = bool((model.q_net.playbook.cpu().numpy() == book).all())
        for net in (model.q_net, model.q_net_target):
            net.playbook.copy_(th.as_tensor(book))
        crowd = crowd_scores(model, kwargs, trials)
        SLOW["on"] = False  # the open container: the critic's own choice
        table = slot_accuracy(model, kwargs, per_slot, seed=2024)
        open_share = table.in_slot.sum() / table.tosses.sum()  # no box to move: success
        print(
            f"{label}: among boxes {np.mean(list(crowd.values())):.1%} (mean of 12 C-patterns, "
            f"{trials} each), open container {open_share:.1%} ({table.tosses.sum()}); book built in "
            f"{built:.0f} s, {'the same as' if same else 'not'} the run's own\n  "
            + " ".join(f"{k} {v:.0%}" for k, v in crowd.items()),
            flush=True,
        )
    sb3_toss.models.load_toss_model = load


def run_files(parser: argparse.ArgumentParser, run: Path, name: str) -> list[Path]:
    """A training run's ``rewards.csv``, ``config.json`` and ``model.zip``; exit 2 if one
    is missing."""
    files = [run / f for f in ("rewards.csv", "config.json", "model.zip")]
    if not all(f.is_file() for f in files):
        parser.exit(2, f"{name}: {run}: not a run folder (rewards.csv, config.json, model.zip)\n")
    return files


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", type=Path, help="a training run folder (rewards.csv, config.json)")
    parser.add_argument("--tosses", type=int, default=None, help="crowd tosses (default all)")
    parser.add_argument("--slow", type=float, nargs="+", default=None, metavar="LAM")
    parser.add_argument("--trials", type=int, default=30, help="--slow: tosses per C-pattern")
    parser.add_argument("--per-slot", type=int, default=10, help="--slow: open tosses per slot")
    args = parser.parse_args()
    name = "crowd_softness.py"
    files = run_files(parser, args.run, name)
    if (args.tosses is not None and args.tosses < 1) or args.trials < 1 or args.per_slot < 1:
        parser.exit(2, f"{name}: --tosses, --trials and --per-slot must be at least 1\n")
    if args.slow is not None and any(lam < 0 for lam in args.slow):
        parser.exit(2, f"{name}: --slow {args.slow}: every lam must be 0 or more\n")
    try:
        cfg = json.loads(files[1].read_text())
    except ValueError as exc:
        parser.exit(2, f"{name}: {files[1]}: {exc}\n")
    if cfg.get("paper_state") or cfg.get("crowd_episodes") == 0:
        parser.exit(2, f"{name}: {args.run}: no crowd stage in this run\n")
    if args.slow is not None and cfg.get("crowd_playbook") is False:
        parser.exit(2, f"{name}: --slow: {args.run} was trained without a playbook\n")
    th.set_num_threads(1)
    t0 = time.perf_counter()
    try:
        frame = retoss(args.run, cfg, args.tosses)
    except (ValueError, KeyError, AttributeError) as exc:  # a log without the run's columns
        parser.exit(2, f"{name}: {args.run / 'rewards.csv'}: not a training log ({exc!r})\n")
    if frame.empty:
        parser.exit(2, f"{name}: {args.run}: its rewards.csv holds no crowd-stage toss\n")
    print(f"{args.run}: {cfg.get('object_name')}")
    report(frame)
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.slow is not None:
        try:
            wrappers = {f"lam {lam:g}": partial(slow_search, lam=lam) for lam in args.slow}
            score_books(args.run, cfg, wrappers, args.trials, args.per_slot)
        except (ValueError, KeyError, OSError) as exc:  # a file that is no model: names it
            parser.exit(2, f"{name}: {exc}\n")


if __name__ == "__main__":
    main()
