"""
The open container's book against the model's own choice, scored by greedy tosses in
physics at every slot of the empty container.

For each model and ``--seeds`` value, the book is built as training builds it
(``sb3_toss.envs.playbook.build_open_book``: for each slot, successive halving among the
model's distinct deterministic tosses there, the model itself competing, in scenes of
fresh grasps), then both the model alone and the model with the book toss ``--per-slot``
times at each of the 20 slots with the same grasps (``slot_accuracy``, grasp seed 1000 +
seed). The book acts through a wrapper that tosses a slot's entry wherever the target is
that slot's centre, so any target-conditioned model can be measured, one trained without a
crowd stage too; a model that has a book of its own is measured without it, or, with
``--own``, with its own book against none (nothing built; ``--seeds`` then seed the grasps).

Usage::

    python benchmarks/open_book.py runs/O2-seed0/model.zip --seeds 0 1 2
    python benchmarks/open_book.py runs/O1-seed0/model.zip --rounds 2:8 8:3 16:1
    python benchmarks/open_book.py runs/O2-seed0/model.zip --own --seeds 0 1 2
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import torch as th

from sb3_toss.accuracy import slot_accuracy
from sb3_toss.bdqn.policies import book_slot
from sb3_toss.envs.playbook import CANDIDATES, OPEN_ROUNDS, build_open_book, check_rounds
from sb3_toss.envs.scene import COLS, ROWS
from sb3_toss.envs.toss_env import observes_neighbours
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model


class WithBook:
    """``model`` tossing ``book``'s entry (0-based bins, -1: none) at a slot's centre."""

    def __init__(self, model, book: np.ndarray) -> None:
        self.model, self.book = model, book
        self.start = np.asarray(model.q_net.action_start)
        self.observation_space = model.observation_space
        self.policy = model.policy

    def predict(self, obs: np.ndarray, deterministic: bool = True, **kwargs):
        actions, state = self.model.predict(obs, deterministic=deterministic, **kwargs)
        batch = obs.ndim > 1
        obs, actions = np.atleast_2d(obs), np.atleast_2d(actions).copy()
        slot, centre = (t.numpy() for t in book_slot(th.as_tensor(obs), ROWS, COLS))
        entry = self.book[slot]
        use = centre & (entry >= 0).all(axis=1)
        actions[use] = entry[use] + self.start
        return (actions if batch else actions[0]), state


def rate(table) -> tuple[float, list[float]]:
    rows = table.groupby("row")["in_slot"].sum() / table.groupby("row")["tosses"].sum()
    return float(table.in_slot.sum() / table.tosses.sum()), rows.round(3).tolist()


def rounds_arg(text: str) -> tuple[int, int]:
    try:
        scenes, keep = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected SCENES:KEPT") from None
    return scenes, keep


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("models", type=Path, nargs="+", help="target-conditioned model .zip files")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="book and grasp seeds")
    parser.add_argument("--rounds", type=rounds_arg, nargs="+", help="SCENES:KEPT (OPEN_ROUNDS)")
    parser.add_argument("--candidates", type=int, default=CANDIDATES)
    parser.add_argument("--per-slot", type=int, default=30, help="scored tosses per slot")
    parser.add_argument("--n-jobs", type=int, default=1, help="worker processes of the build")
    parser.add_argument("--own", action="store_true", help="the model's own book, none built")
    args = parser.parse_args()
    rounds = tuple(args.rounds) if args.rounds else OPEN_ROUNDS
    try:
        check_rounds(rounds)
    except UsageError as exc:
        parser.error(str(exc))
    if min(args.candidates, args.per_slot, args.n_jobs) < 1 or min(args.seeds) < 0:
        parser.error("--candidates, --per-slot and --n-jobs must be >= 1, --seeds >= 0")
    for path in args.models:
        if not path.is_file():
            parser.error(f"{path}: no such model file")
    th.set_num_threads(1)
    for path in args.models:
        try:
            model = load_toss_model(path)
        except UsageError as exc:
            parser.error(str(exc))
        if model.observation_space.shape[0] < 6:
            parser.error(f"{path}: a paper-state model has one slot, no container to book")
        own = getattr(model.q_net, "open_book", None)
        if args.own and own is None:
            parser.error(f"{path}: --own needs a model with an open book (trained with one)")
        env_kwargs: dict = {"arm": "hand"}
        config = path.parent / "config.json"
        if config.is_file():
            saved = json.loads(config.read_text())
            env_kwargs = {"object_name": saved.get("object_name", "O1"), "arm": saved["arm"]}
            if saved.get("size_mm"):
                env_kwargs = {"size_mm": tuple(saved["size_mm"]), "arm": saved["arm"]}
        env_kwargs["observe_neighbours"] = observes_neighbours(model)
        with tempfile.TemporaryDirectory() as tmp:
            bare = path
            saved_book = None if own is None else own.numpy().copy()
            if own is not None:  # measured without its own book, built from the critic
                for net in (model.q_net, model.q_net_target):
                    net.open_book.fill_(-1)
                bare = Path(tmp) / "model.zip"
                model.save(bare)
            for seed in args.seeds:
                t0 = time.perf_counter()
                if args.own:
                    book = saved_book
                else:
                    book, _ = build_open_book(
                        str(bare), env_kwargs, seed, args.n_jobs, rounds, args.candidates
                    )
                build_s = time.perf_counter() - t0
                alone = rate(slot_accuracy(model, env_kwargs, args.per_slot, 1000 + seed))
                booked = rate(
                    slot_accuracy(WithBook(model, book), env_kwargs, args.per_slot, 1000 + seed)
                )
                record = {"model": str(path), "seed": seed, "book": "own" if args.own else "built"}
                record |= {"rounds": None if args.own else [list(r) for r in rounds]}
                record |= {"model_alone": round(alone[0], 3), "with_book": round(booked[0], 3)}
                record |= {"entries": int((book >= 0).all(axis=1).sum()), "build_s": round(build_s)}
                record |= {"rows_alone": alone[1], "rows_book": booked[1]}
                print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
