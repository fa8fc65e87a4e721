"""
The crowd playbook against the crowd ranker, on one trained model, in pt-table's scenes.

A model trained with a crowd stage (its ranker) is given a playbook built anew from its own
tosses (``sb3_toss.envs.playbook``: for every slot and number of boxes beside it, the
model's greedy tosses for that slot, successive halving among such boxes; a playbook it was
trained with is set aside), in the same process. Both then toss pt-table's scenes
(``--trials`` per C-pattern, its seeds): the model on its ranker alone, and the model
acting on the playbook wherever a box stands beside the slot.
Printed: the playbook's cost, Table I's mean, its rank correlation with the paper's, and
every C-pattern's rate, for both.

Usage::

    python benchmarks/crowd_playbook.py report/seed0/runs/O1/model.zip --object O1 \\
        --trials 30 --n-jobs 2
"""

import argparse
import copy
import time

import numpy as np
import torch as th
from online_learners import pt_table

from sb3_toss.commands.pt_table import check_output
from sb3_toss.envs.playbook import ROUNDS, build_playbook, check_rounds
from sb3_toss.envs.scene import COLS, ROWS
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.patterns import ALL_CPATTERNS


def with_playbook(model, book: np.ndarray):
    """A copy of a crowd model that acts on ``book`` (all -1: on none, the ranker alone); it
    saves and loads with it, as a model trained with the playbook does."""
    other = copy.deepcopy(model)
    for net in (other.q_net, other.q_net_target):
        net.crowd = {**net.crowd, "playbook": [ROWS, COLS]}
        net.register_buffer("playbook", th.as_tensor(book))
    other.policy_kwargs["crowd"] = {**other.policy_kwargs["crowd"], "playbook": [ROWS, COLS]}
    return other


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", help="a model trained with the crowd ranker (the default)")
    parser.add_argument("--object", default="O1")
    parser.add_argument("--trials", type=int, default=30, help="tosses per C-pattern")
    parser.add_argument("--n-jobs", type=int, default=2, help="processes building the playbook")
    parser.add_argument("--seed", type=int, default=0, help="pt-table's --seed and the build's")
    parser.add_argument(
        "--lobs", type=int, default=0, help="steep lobs added to each combination's candidates"
    )
    parser.add_argument(
        "--rounds",
        nargs="+",
        default=None,
        metavar="SCENES,KEPT",
        help="the halving's rounds, e.g. 2,8 8,3 16,1 (default the playbook's ROUNDS)",
    )
    parser.add_argument(
        "--save",
        default=None,
        metavar="ZIP",
        help="also save the model with its playbook (with the run's --seed: what training "
        "with the playbook makes of the same crowd stage)",
    )
    args = parser.parse_args()
    try:
        try:
            rounds = tuple(tuple(int(v) for v in r.split(",")) for r in args.rounds or ()) or ROUNDS
        except ValueError:
            raise UsageError(
                f"--rounds {' '.join(args.rounds)}: expected SCENES,KEPT pairs"
            ) from None
        check_rounds(rounds)
        if args.lobs < 0:
            raise UsageError(f"--lobs {args.lobs}: must be 0 or more")
        if args.trials < 1 or args.n_jobs < 1:
            raise UsageError(f"--trials {args.trials}, --n-jobs {args.n_jobs}: must be >= 1")
        check_output(args.save, "--save", suffixes=(".zip",))
        obj = get_object(args.object)
        model = load_toss_model(args.model)
        if getattr(model.q_net, "crowd", None) is None:
            raise UsageError(f"{args.model}: not a crowd model (train it with a crowd stage)")
    except UsageError as err:
        parser.exit(2, f"crowd_playbook.py: {err}\n")
    t0 = time.time()
    book, log = build_playbook(
        args.model, {"object_name": obj.name}, args.seed, args.n_jobs, rounds, lobs=args.lobs
    )
    built = time.time() - t0
    tosses = sum(row[4] for row in log)
    print(f"playbook: {len(log)} candidates, {tosses} tosses, {built:.0f} s ({args.n_jobs} jobs)")
    if args.save:
        with_playbook(model, book).save(args.save)
        print(f"model with its playbook: {args.save}")
    # A model trained with a playbook (today's default) is scored without it as the ranker.
    rows = {
        "ranker": with_playbook(model, np.full_like(book, -1)),
        "playbook": with_playbook(model, book),
    }
    print(f"{'model':20} {'mean':>5} {'rho':>5}  " + " ".join(p.name for p in ALL_CPATTERNS))
    # pt-table's scenes and scoring, as online_learners.py measures a learner among boxes.
    scoring = argparse.Namespace(object=obj.name, pt_trials=args.trials)
    for name, m in rows.items():
        scores = pt_table(m, scoring, args.seed)
        cells = " ".join(f"{100 * scores['pt'][p.name]:6.0f}" for p in ALL_CPATTERNS)
        print(f"{name:20} {100 * scores['pt_mean']:5.1f} {scores['spearman']:5.2f}  {cells}")
    print(f"({time.time() - t0:.0f} s; halving rounds {list(rounds)}; {args.trials} per pattern)")


if __name__ == "__main__":
    main()
