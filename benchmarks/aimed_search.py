"""
An experiment for the critic's greedy search: start it from actions aimed at the target.

The critic's search starts from 2,048 fixed random actions, of which only a few are aimed
at a near row and arrive upright (``benchmarks/landing_by_row.py``). Here a trained model
with the ballistic input (``action_features="toss-ballistic"``, target-conditioned) acts
instead from as many actions (its ``candidates``) drawn from a fixed pool of ``--pool``
random ones whose ballistic landing lies within ``--window`` of the target along the swing
plane and whose tool arrives within ``--tilt`` of upright
(:class:`~sb3_toss.envs.ballistic.AimedStarts`, what ``aimed_search`` gives a trained
model), followed by the model's own coordinate sweeps. The weights are unchanged: only
where the search looks. Printed: the per-row and overall share
in slot with the model's own search and with the aimed one, on the same scenes and grasps
as ``benchmarks/toss_accuracy.py``.

Usage::

    python benchmarks/aimed_search.py runs/O1-seed0/model.zip
"""

import argparse
import json
import time

import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.accuracy import slot_accuracy
from sb3_toss.bdqn.policies import make_search_starts
from sb3_toss.envs.ballistic import aimed_starts_spec
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object


def rows_of(table) -> dict:
    per_row = table.groupby("row")["in_slot"].sum() / table.groupby("row")["tosses"].sum()
    return {
        "all": round(float(table["in_slot"].sum() / table["tosses"].sum()), 3),
        "rows": per_row.round(3).tolist(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", help="a target-conditioned model with the ballistic input")
    parser.add_argument("--object", default="O1")
    parser.add_argument("--per-slot", type=int, default=15)
    parser.add_argument("--seed", type=int, default=2024, help="scenes and grasps")
    parser.add_argument("--window", type=float, default=0.10, help="ballistic aim window (m)")
    parser.add_argument("--tilt", type=float, default=0.8, help="tilt at landing (rad)")
    parser.add_argument("--pool", type=int, default=65536, help="random actions to pick from")
    args = parser.parse_args()
    if args.per_slot < 1:
        parser.error(f"--per-slot {args.per_slot}: must be at least 1")
    th.set_num_threads(1)
    try:  # every bad input before the first toss, as one line
        model = load_toss_model(args.model)
        spec = aimed_starts_spec(
            get_object(args.object), pool=args.pool, window=args.window, tilt=args.tilt
        )
        starts = make_search_starts(spec)
    except ValueError as exc:
        parser.error(str(exc))
    net = model.q_net
    if net.head != "critic" or net.action_features != "toss-ballistic":
        parser.error(f"{args.model}: needs a critic with action_features='toss-ballistic'")
    if model.observation_space.shape != (6,):
        parser.error(f"{args.model}: needs the target-conditioned observation")
    t0 = time.perf_counter()
    env_kwargs = {"object_name": args.object}
    own = rows_of(slot_accuracy(model, env_kwargs, args.per_slot, args.seed))
    net.search_starts, net.starts_module = spec, starts
    aimed = rows_of(slot_accuracy(model, env_kwargs, args.per_slot, args.seed))
    print(json.dumps({"model": args.model, "own_search": own, "aimed_search": aimed}))
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
