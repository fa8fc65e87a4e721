"""
An experiment for the critic's greedy search: start it from actions aimed at the target.

The critic's search starts from 2,048 fixed random actions, of which only a few are aimed
at a near row and arrive upright (``benchmarks/landing_by_row.py``). Here a trained model
with the ballistic input (``action_features="toss-ballistic"``, target-conditioned) acts
instead from ``--starts`` actions drawn from a fixed pool of random ones whose ballistic
landing lies within ``--window`` of the target along the swing plane and whose tool
arrives within ``--tilt`` of upright, followed by the model's own coordinate sweeps. The
weights are unchanged: only where the search looks. Printed: the per-row and overall share
in slot with the model's own search and with the aimed one, on the same scenes and grasps
as ``benchmarks/toss_accuracy.py``.

Usage::

    python benchmarks/aimed_search.py runs/O1-seed0/model.zip
"""

import argparse
import json
import time

import numpy as np
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.accuracy import slot_accuracy
from sb3_toss.envs.ballistic import FEATURES, toss_features
from sb3_toss.envs.relabel import TossRelabeller
from sb3_toss.envs.toss_env import ACTION_NVEC
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.reward import RewardConfig


def aimed_search(net, relabeller: TossRelabeller, args: argparse.Namespace):
    """A replacement for ``net._search``: aimed starts per observation, then the sweeps."""
    rng = np.random.default_rng(args.pool_seed)
    pool = np.stack([rng.integers(n, size=args.pool) for n in ACTION_NVEC], axis=1)
    features = toss_features(pool)
    land = features[:, FEATURES.index("land_s")]
    tilt = np.abs(features[:, FEATURES.index("land_tilt")])
    pool = th.as_tensor(pool)
    factor = th.arange(net.n_branches)

    def search(obs_features: th.Tensor, candidates=None, sweeps=None) -> th.Tensor:
        best_rows = []
        for row in obs_features:
            target = relabeller.plane[relabeller.slot_index(row[-2:].numpy())]
            aimed = np.flatnonzero((np.abs(land - target) < args.window) & (tilt < args.tilt))
            start = pool[aimed[: args.starts]]
            f = row.unsqueeze(0)
            best = start[net._critic(f, start.unsqueeze(0)).max(dim=1).indices]
            for _ in range(net.sweeps if sweeps is None else sweeps):
                for d, n in enumerate(net.bins):
                    trial = th.where(factor == d, th.arange(n).view(1, n, 1), best.unsqueeze(1))
                    chosen = net._critic(f, trial).max(dim=1).indices
                    best = th.where(factor == d, chosen.unsqueeze(1), best)
            best_rows.append(best)
        return th.cat(best_rows)

    return search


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
    parser.add_argument("--starts", type=int, default=2048, help="aimed search starts")
    parser.add_argument("--window", type=float, default=0.10, help="ballistic aim window (m)")
    parser.add_argument("--tilt", type=float, default=0.8, help="tilt at landing (rad)")
    parser.add_argument("--pool", type=int, default=200_000, help="random actions to pick from")
    parser.add_argument("--pool-seed", type=int, default=0)
    args = parser.parse_args()
    th.set_num_threads(1)
    model = load_toss_model(args.model)
    net = model.q_net
    if net.head != "critic" or net.action_features != "toss-ballistic":
        parser.error(f"{args.model}: needs a critic with action_features='toss-ballistic'")
    if model.observation_space.shape != (6,):
        parser.error(f"{args.model}: needs the target-conditioned observation")
    t0 = time.perf_counter()
    env_kwargs = {"object_name": args.object}
    own = rows_of(slot_accuracy(model, env_kwargs, args.per_slot, args.seed))
    relabeller = TossRelabeller(get_object(args.object), RewardConfig())
    net._search = aimed_search(net, relabeller, args)
    aimed = rows_of(slot_accuracy(model, env_kwargs, args.per_slot, args.seed))
    print(json.dumps({"model": args.model, "own_search": own, "aimed_search": aimed}))
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
