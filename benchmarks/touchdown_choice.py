"""
Does knowing where a toss first touches down help choose tosses among boxes?

A run's landing critic learns where the box comes to rest, not where it first lands. Here a
touchdown head (a Gaussian of the first touchdown along the swing plane, beyond the
critic's landing prior) is fitted offline, on the frozen critic's inputs, to ``--tosses``
of the run's main-stage tosses tossed again in the open container with their own grasps.
Then, in pt-table's kind of scenes (``--scenes`` per C-pattern with one to three movable
neighbours), the critic's 32 best actions are each tossed among the boxes and alone in the
open container. Printed per C-pattern: the success among boxes of the action each chooser
picks among the 32: the critic's best; the best-valued one that lands in the open
container; the best-valued one whose open-container touchdown lies 0-2 cm beyond the
slot's centre (both know the true open-container outcome, which no model has); and the
critic's value times the head's probability of a touchdown in a window.

``--playbook SHORT:BEYOND ...`` rebuilds the run's playbook with the critic's proposals among
boxes ranked by value times the head's probability of a touchdown from SHORT cm short of
the slot's centre to BEYOND cm beyond it (``0:3``: 0-3 cm beyond, ``1:3``: 1 cm short to 3
beyond) and scores each book on the same scenes (``crowd_softness.py``'s; ``own``: the run's own
book as trained, not rebuilt). ``--refine s1 s2 c1 ...`` lets the critic move each playbook
entry, per grasp, to the best-valued action within one or two bins of it in one factor
(``s1``, ``s2``) or within one bin in every factor (``c1``), and scores that on the same
scenes (``own``: the entries as built).

Usage::

    python benchmarks/touchdown_choice.py report/seed0/runs/O1 --scenes 20
    python benchmarks/touchdown_choice.py report/seed0/runs/O1 --scenes 0 --playbook own 0:3 1:3
    python benchmarks/touchdown_choice.py report/seed0/runs/O2 --scenes 0 --refine own s1 c1
"""

import argparse
import itertools
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch as th
from crowd_softness import (
    crowd_scores,
    logged_toss,
    reranked,
    run_files,
    run_kwargs,
    score_books,
    touchdown_along,
)
from torch import nn

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.commands.pt_table import PT_TABLE_SEED
from sb3_toss.envs.arrangement import evaluation_set
from sb3_toss.envs.robot import plane_distance
from sb3_toss.envs.scene import ARM_BASE_XY, Grid, World
from sb3_toss.envs.toss import execute_toss
from sb3_toss.envs.toss_env import action_to_angles, make_observation, observes_neighbours
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.patterns import parse_cpattern

PATTERNS = ("C2F1M1", "C3F1M2", "C3F2M1", "C4F1M3", "C4F2M2", "C5F3M2")
#: The critic's best actions the choosers choose among (the crowd ranker's ``k``)
K = 32
#: Touchdown windows (cm beyond the slot's centre) the head's chooser is scored with
WINDOWS = ((0, 2), (0, 3), (-1, 3), (-2, 3))
#: The head's log-variance range (as the landing critic's)
LOG_VAR = (-12.0, 2.0)


def retoss_main(run: Path, cfg: dict, n: int, seed: int) -> pd.DataFrame:
    """``n`` main-stage tosses of the run drawn at random, again in the open container: each
    one's slot, grasp, bins and first touchdown along the plane from the arm's base (m)."""
    log = pd.read_csv(run / "rewards.csv", low_memory=False)
    log = log[log.stage == "main"]
    log = log.sample(min(n, len(log)), random_state=seed)
    world = World(get_object(cfg.get("object_name", "O1")), arm=cfg.get("arm", "hand"))
    empty = np.zeros((world.grid.rows, world.grid.cols), dtype=bool)
    rows = []
    for toss in log.itertuples():
        slot, grasp = logged_toss(toss)
        bins = np.array([getattr(toss, f"a{i}") for i in range(6)])
        path: list[tuple[tuple, tuple]] = []
        neighbours = world.reset(empty)
        execute_toss(world, slot, grasp, *action_to_angles(bins), neighbours, path=path)
        centre = plane_distance(world.grid.slot_center(*slot), ARM_BASE_XY)
        rows.append(
            {"slot": slot, "grasp": grasp, "bins": bins}
            | {"touchdown_s": centre + touchdown_along(world, path, slot)}
        )
    world.close()
    return pd.DataFrame(rows).dropna(subset=["touchdown_s"])


def critic_inputs(model: Any, obs: np.ndarray, bins: np.ndarray) -> tuple[th.Tensor, th.Tensor]:
    """What each of the critic's members reads for (observation, env action) pairs, and the
    landing prior of the actions (m)."""
    q_net = model.q_net
    indices = th.as_tensor(bins, dtype=th.long) - th.as_tensor(np.asarray(q_net.action_start))
    with th.no_grad():
        features = q_net.extract_features(th.as_tensor(obs), q_net.features_extractor)
        code, prior = q_net._action_code(indices, features.dtype)
    return th.cat([features, code], dim=-1), prior


def fit_head(model: Any, obj: Any, frame: pd.DataFrame, seed: int) -> nn.Module:
    """A touchdown head fitted to the retossed tosses: outputs (touchdown less the landing
    prior, log-variance)."""
    grid = Grid(obj)
    empty = np.zeros((grid.rows, grid.cols), dtype=bool) if observes_neighbours(model) else None
    obs = np.stack(
        [
            make_observation(g, obj, grid, s, False, empty)
            for g, s in zip(frame.grasp, frame.slot, strict=True)
        ]
    )
    x, prior = critic_inputs(model, obs, np.stack(frame.bins))
    y = th.as_tensor(frame.touchdown_s.to_numpy(dtype=np.float32)) - prior
    gen = th.Generator().manual_seed(seed)
    th.manual_seed(seed)
    head = nn.Sequential(
        nn.Linear(x.shape[1], 256), nn.ReLU(), nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, 2)
    )
    optimizer = th.optim.Adam(head.parameters(), lr=1e-3)
    order = th.randperm(len(y), generator=gen)
    val, train = order[: len(y) // 10], order[len(y) // 10 :]

    def nll(rows: th.Tensor) -> th.Tensor:
        out = head(x[rows])
        log_var = out[:, 1].clamp(*LOG_VAR)
        return (0.5 * (log_var + (y[rows] - out[:, 0]) ** 2 / log_var.exp())).mean()

    for _ in range(60):
        batches = train[th.randperm(len(train), generator=gen)].split(128)
        for rows in batches:
            loss = nll(rows)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with th.no_grad():
        error = (head(x[val])[:, 0] - y[val]).abs().mean()
    print(
        f"touchdown head: {len(train)} tosses fitted, mean error {100 * error:.1f} cm on "
        f"{len(val)} held out (touchdown less the prior: sd {100 * y.std():.1f} cm)"
    )
    return head


def window_probability(
    head: nn.Module,
    x: th.Tensor,
    prior: th.Tensor,
    target: th.Tensor,
    lo: float,
    hi: float,
) -> th.Tensor:
    """The head's probability that the box first touches down ``lo``-``hi`` (m) beyond the
    target's distance along the plane."""
    out = head(x)
    normal = th.distributions.Normal(prior + out[..., 0], th.exp(0.5 * out[..., 1].clamp(*LOG_VAR)))
    return normal.cdf(target + hi) - normal.cdf(target + lo)


def choosers(model: Any, head: nn.Module, obj: Any, scenes: int, seed: int) -> None:
    """Toss the critic's best ``K`` in each scene among boxes and in the open container, and
    print what each chooser's pick lands among boxes."""
    q_net = model.q_net
    world = World(obj, arm="hand")
    grid = world.grid
    empty = np.zeros((grid.rows, grid.cols), dtype=bool)
    start = np.asarray(q_net.action_start)
    seeing = observes_neighbours(model)
    rows = []
    for name in PATTERNS:
        pattern = parse_cpattern(name)
        for scene, env in enumerate(
            evaluation_set(obj, scenes, PT_TABLE_SEED + seed, patterns=[pattern])
        ):
            grasp = env.grasp_for(obj, 0)
            obs = make_observation(
                grasp, obj, grid, env.slot, False, env.occupancy if seeing else None
            )
            obs_t = th.as_tensor(obs[None])
            with th.no_grad():
                features = q_net.extract_features(obs_t, q_net.features_extractor)
                pool = q_net.starts_module(features, 2048)[0]
                values = q_net.critic_values(obs_t.expand(len(pool), -1), pool)
                best = th.argsort(values, descending=True)[:K]
                actions = pool[best].numpy() + start
                x, prior = critic_inputs(model, np.repeat(obs[None], K, 0), actions)
                target = q_net.starts_module.target_distance(features).expand(K)
                p = {
                    w: window_probability(head, x, prior, target, w[0] / 100, w[1] / 100)
                    for w in WINDOWS
                }
            for k, bins in enumerate(actions):
                angles = action_to_angles(bins)
                crowd = execute_toss(
                    world, env.slot, grasp, *angles, world.reset(env.occupancy)
                ).in_slot
                path: list[tuple[tuple, tuple]] = []
                alone = execute_toss(world, env.slot, grasp, *angles, world.reset(empty), path=path)
                rows.append(
                    {"pattern": name, "scene": scene, "k": k, "value": float(values[best[k]])}
                    | {"crowd": bool(crowd), "open": bool(alone.in_slot)}
                    | {"touchdown": touchdown_along(world, path, env.slot)}
                    | {f"p{w}": float(p[w][k]) for w in WINDOWS}
                )
        print(f"  {name} tossed", flush=True)
    world.close()
    frame = pd.DataFrame(rows)
    soft = frame.open & (frame.touchdown > 0.0) & (frame.touchdown <= 0.02)
    scores = {
        "the critic's best": frame.value,
        "best landing in the open (true)": frame.value + frame.open,
        "best landing in the open 0-2 cm beyond (true)": frame.value + frame.open + soft,
    } | {
        f"value x head's P(touchdown {w[0]} to {w[1]} cm)": frame.value * frame[f"p{w}"]
        for w in WINDOWS
    }
    table = {}
    for label, score in scores.items():
        picked = frame.loc[frame.assign(s=score).groupby(["pattern", "scene"]).s.idxmax()]
        table[label] = picked.groupby("pattern").crowd.mean()
    table[f"one of the {K} lands (oracle)"] = (
        frame.groupby(["pattern", "scene"]).crowd.any().groupby("pattern").mean()
    )
    out = pd.DataFrame(table).T[list(PATTERNS)]
    out["mean"] = out.mean(axis=1)
    print(
        f"success among boxes of each chooser's pick among the critic's {K} best, {scenes} scenes each:"
    )
    print((100 * out).round(1).to_string())


def soft_search(model: Any, head: nn.Module, lo: float, hi: float) -> Any:
    """``model`` whose critic ranks actions among boxes (while ``SLOW["on"]``) by its value
    times the head's probability of a touchdown ``lo``-``hi`` (m) beyond the target."""
    net = model.q_net

    def adjust(value: th.Tensor, features: th.Tensor, indices: th.Tensor) -> th.Tensor:
        code, prior = net._action_code(indices, features.dtype)
        rows = features.unsqueeze(1).expand(-1, indices.shape[1], -1)
        target = net.starts_module.target_distance(features).unsqueeze(1)
        x = th.cat([rows, code], dim=2)
        return value * window_probability(head, x, prior, target, lo, hi)

    return reranked(model, adjust)


def refined(model: Any, mode: str) -> Any:
    """``model`` whose playbook entries the critic moves per grasp to its best-valued action
    within the ``mode`` neighbourhood (``s1``, ``s2``: one factor by up to one or two bins;
    ``c1``: every factor by up to one bin)."""
    net = model.q_net
    if mode.startswith("s"):
        steps = int(mode[1:])
        offsets = [np.zeros(6, dtype=int)]
        for d, v, sign in itertools.product(range(6), range(1, steps + 1), (-1, 1)):
            offsets.append(np.eye(6, dtype=int)[d] * v * sign)
        offsets = th.as_tensor(np.stack(offsets))
    else:
        offsets = th.as_tensor(list(itertools.product(range(-1, 2), repeat=6)))
    top = th.as_tensor(np.asarray(net.nvec)) - 1
    entry_of = net.playbook_entry

    def entry(obs: th.Tensor) -> th.Tensor:
        book = entry_of(obs)
        valid = (book >= 0).all(dim=1, keepdim=True)
        features = net.extract_features(obs, net.features_extractor)
        near = (book.unsqueeze(1) + offsets).clamp(th.zeros_like(top), top)
        best = near[th.arange(len(book)), net._critic(features, near).argmax(dim=1)]
        return th.where(valid, best, book)

    net.playbook_entry = entry
    return model


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", type=Path, help="a training run folder (rewards.csv, config.json)")
    parser.add_argument("--tosses", type=int, default=16000, help="main-stage tosses for the head")
    parser.add_argument("--scenes", type=int, default=20, help="scenes per C-pattern (0: none)")
    parser.add_argument("--seed", type=int, default=11)
    parser.add_argument("--playbook", nargs="+", default=[], metavar="SHORT:BEYOND")
    parser.add_argument("--refine", nargs="+", default=[], choices=("own", "s1", "s2", "c1"))
    parser.add_argument("--trials", type=int, default=30, help="scenes per C-pattern (books)")
    args = parser.parse_args()
    name = "touchdown_choice.py"
    files = run_files(parser, args.run, name)
    if args.tosses < 100 or args.scenes < 0 or args.trials < 1 or args.seed < 0:
        parser.exit(
            2,
            f"{name}: --tosses must be at least 100, --scenes and --seed 0 or more, --trials 1 "
            "or more\n",
        )
    windows = {}
    for item in args.playbook:
        if item == "own":
            windows[item] = None
            continue
        short, sep, beyond = item.partition(":")
        try:
            windows[item] = (-float(short) / 100, float(beyond) / 100)
        except ValueError:
            parser.exit(2, f"{name}: --playbook {item!r}: expected SHORT:BEYOND in cm, or own\n")
        if not sep or windows[item][0] >= windows[item][1]:
            parser.exit(2, f"{name}: --playbook {item!r}: an empty window (cm short:beyond)\n")
    try:
        cfg = json.loads(files[1].read_text())
        model = load_toss_model(files[2])
        obj = get_object(cfg.get("object_name", "O1"))
    except (ValueError, UsageError, KeyError, OSError) as exc:
        parser.exit(2, f"{name}: {args.run}: {exc}\n")
    if getattr(model.q_net, "landing", None) is None or cfg.get("paper_state"):
        parser.exit(2, f"{name}: {args.run}: not a target-conditioned landing critic\n")
    if (windows or args.refine) and getattr(model.q_net, "playbook", None) is None:
        parser.exit(2, f"{name}: {args.run}: the run has no playbook\n")
    th.set_num_threads(1)
    t0 = time.perf_counter()
    head = None
    if args.scenes or any(w is not None for w in windows.values()):
        head = fit_head(model, obj, retoss_main(args.run, cfg, args.tosses, args.seed), args.seed)
        print(f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if args.scenes:
        choosers(model, head, obj, args.scenes, args.seed)
        print(f"({time.perf_counter() - t0:.0f} s)", flush=True)
    if "own" in windows:  # the run's own book as trained: no rebuild needed
        crowd = crowd_scores(load_toss_model(files[2]), run_kwargs(cfg), args.trials)
        print(
            f"own (the run's book): among boxes {np.mean(list(crowd.values())):.1%} (mean of 12 "
            f"C-patterns, {args.trials} each)\n  "
            + " ".join(f"{k} {v:.0%}" for k, v in crowd.items()),
            flush=True,
        )
    wrappers = {
        label: (lambda m, w=w: soft_search(m, head, *w))
        for label, w in windows.items()
        if w is not None
    }
    if wrappers:
        with th.no_grad():
            score_books(args.run, cfg, wrappers, args.trials, 1)
    for mode in args.refine:
        changed = load_toss_model(files[2])
        if mode != "own":
            refined(changed, mode)
        crowd = crowd_scores(changed, run_kwargs(cfg), args.trials)
        print(
            f"{mode}: among boxes {np.mean(list(crowd.values())):.1%} (mean of 12 C-patterns, "
            f"{args.trials} each)\n  " + " ".join(f"{k} {v:.0%}" for k, v in crowd.items()),
            flush=True,
        )
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
