"""
The crowd playbook against the crowd ranker, on one trained model, in pt-table's scenes.

A model trained with a crowd stage (its ranker) is given a playbook built anew from its own
tosses (``sb3_toss.envs.playbook``: for every slot and number of boxes beside it, the
model's greedy tosses for that slot, successive halving among such boxes; a playbook it was
trained with is set aside), in the same process, once per ``--variants`` build: as before,
with the model's own choice among the candidates (``model``), with entries for slots whose
only neighbouring boxes stand in the diagonal cells (``diagonal``), or both (today's
training). All then toss pt-table's scenes (``--trials`` per C-pattern, its seeds): the
model on its ranker alone, and the model acting on each playbook.
Printed: each playbook's cost, Table I's mean, its rank correlation with the paper's, and
every C-pattern's rate.

Usage::

    python benchmarks/crowd_playbook.py report/seed0/runs/O1/model.zip --object O1 \\
        --trials 30 --n-jobs 2
    python benchmarks/crowd_playbook.py report/seed0/runs/O1/model.zip --object O1 \\
        --lobs 32 --variants playbook diagonal-model
    python benchmarks/crowd_playbook.py report/seed1/runs/O1/model.zip --object O1 \\
        --as-trained 3186 --seed 1 --variants diagonal-model --save O1-new.zip
    python benchmarks/crowd_playbook.py report/seed0/runs/O1/model.zip --object O1 \\
        --as-trained 5304 --seed 0 --variants diagonal-model-critic --n-jobs 1
"""

import argparse
import copy
import time
from pathlib import Path

import numpy as np
import pandas as pd
import torch as th
from online_learners import pt_table

from sb3_toss.commands.pt_table import check_output
from sb3_toss.envs.playbook import (
    CANDIDATES,
    LOG_COLUMNS,
    ROUNDS,
    build_playbook,
    check_rounds,
    scaled,
)
from sb3_toss.envs.scene import COLS, ROWS
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.patterns import ALL_CPATTERNS

#: The builds ``--variants`` compares: (diagonal, model_candidate, ranked) of
#: ``build_playbook``; ``diagonal-model`` is today's training, ``diagonal-model-critic``
#: training's ``playbook_ranked=false``
VARIANTS = {
    "playbook": (False, False, True),
    "model": (False, True, True),
    "diagonal": (True, False, True),
    "diagonal-model": (True, True, True),
    "diagonal-model-critic": (True, True, False),
}


def with_playbook(model, book: np.ndarray, diagonal: bool = False):
    """A copy of a crowd model that acts on ``book`` (all -1: on none, the ranker alone; with
    ``diagonal``, its first entry per slot is for boxes in the diagonal cells alone); it
    saves and loads with it, as a model trained with the playbook does."""
    other = copy.deepcopy(model)
    spec = {"playbook": [ROWS, COLS], "diagonal": diagonal}
    for net in (other.q_net, other.q_net_target):
        net.crowd = {**net.crowd, **spec}
        net.register_buffer("playbook", th.as_tensor(book))
    other.policy_kwargs["crowd"] = {**other.policy_kwargs["crowd"], **spec}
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
        "--as-trained",
        type=int,
        default=None,
        metavar="TOSSES",
        help="build as a run whose crowd stage made TOSSES tosses does (its candidates and "
        "rounds scaled, as many steep lobs; the run's --seed); overrides --lobs and --rounds",
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        choices=list(VARIANTS),
        default=["playbook"],
        help="builds to compare: the playbook as before, with the model's own choice among "
        "the candidates, with entries for boxes in the diagonal cells alone, or both, and "
        "both with the critic's own choices as candidates (the ranker set aside)",
    )
    parser.add_argument(
        "--save",
        default=None,
        metavar="ZIP",
        help="also save the model with the last variant's playbook, and its log as "
        "playbook.csv beside it (with the run's --seed and --as-trained: what training with "
        "that playbook makes of the same crowd stage)",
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
        candidates = CANDIDATES
        if args.as_trained is not None:
            if args.as_trained < 0:
                raise UsageError(f"--as-trained {args.as_trained}: must be 0 or more")
            candidates, rounds = scaled(args.as_trained, ROUNDS)
            args.lobs = candidates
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
    rows = {}
    for variant in args.variants:
        diagonal, with_model, ranked = VARIANTS[variant]
        start = time.time()
        book, log = build_playbook(
            args.model,
            {"object_name": obj.name},
            args.seed,
            args.n_jobs,
            rounds,
            candidates=candidates,
            lobs=args.lobs,
            diagonal=diagonal,
            model_candidate=with_model,
            ranked=ranked,
        )
        tosses = sum(row[4] for row in log)
        kept = sum(row[3] == "model" and row[6] for row in log)
        print(
            f"{variant}: {len(log)} candidates, {tosses} tosses, {time.time() - start:.0f} s "
            f"({args.n_jobs} jobs), the model kept in {kept} combinations"
        )
        rows[variant] = with_playbook(model, book, diagonal)
        if args.save and variant == args.variants[-1]:
            rows[variant].save(args.save)
            log_path = Path(args.save).with_name("playbook.csv")
            pd.DataFrame(log, columns=list(LOG_COLUMNS)).to_csv(log_path, index=False)
            print(f"model with its playbook: {args.save}, its log: {log_path}")
    # A model trained with a playbook (today's default) is scored without it as the ranker,
    # and as trained, with its own.
    rows = {"ranker": with_playbook(model, np.full_like(book, -1), diagonal)} | rows
    if getattr(model.q_net, "playbook", None) is not None:
        rows = {"as trained": model} | rows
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
