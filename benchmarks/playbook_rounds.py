"""
Which successive-halving schedule picks the crowd playbook's best toss, and at what cost?

For every (slot, C-pattern) of the playbook, its candidates as a run's playbook builds them
(the model's own tosses and as many steep lobs) go through each schedule, each toss counted
as the playbook counts it (``success``: in the slot, the other boxes in place). A toss's outcome is a function of the combination,
the scene's index and the action: the scene's seed fixes the boxes and the grasp, so every
schedule is scored on the same tosses where they overlap, and the simulator tosses each
(scene, action) once. Each schedule's winner is then tossed in the same held-out scenes.
Printed per schedule: the winners' mean held-out rate, its difference from the first
schedule's (mean and standard error over the combinations, paired) and the tosses the
schedule costs a playbook build.

Usage::

    python benchmarks/playbook_rounds.py report/seed0/runs/O1/model.zip --object O1 \\
        --schedules 2,8/8,3/16,1 2,8/8,3/48,1 16:2,8/8,3/48,1 --held-out 48
"""

import argparse
import multiprocessing

import numpy as np

from sb3_toss.envs import playbook
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.patterns import ALL_CPATTERNS, parse_cpattern

#: Seed bases of the schedules' scenes and of the held-out scenes
SELECT, HELD_OUT = 1, 999


def parse_schedule(text: str, candidates: int) -> tuple[int, tuple[tuple[int, int], ...]]:
    """``"16:4,8/8,3/48,1"`` -> (16, ((4, 8), (8, 3), (48, 1))): the model's tosses that make
    the candidates, and as many steep lobs (``candidates`` without the prefix), then
    (scenes, kept) per round."""
    try:
        head, _, body = text.rpartition(":")
        n = int(head) if head else candidates
        rounds = tuple(tuple(int(v) for v in part.split(",")) for part in body.split("/"))
        if n < 1 or any(len(r) != 2 for r in rounds):
            raise ValueError
    except ValueError:
        raise UsageError(
            f"--schedules {text!r}: expected [candidates:]scenes,kept/scenes,kept/..."
        ) from None
    playbook.check_rounds(rounds)
    return n, rounds


def score(job: tuple) -> tuple[list[float], list[int]]:
    """One combination: each schedule's winner's held-out rate and the schedule's tosses."""
    slot, name, seed, schedules, held_out = job
    env = playbook.worker_env()
    index = ALL_CPATTERNS.index(parse_cpattern(name))
    options = {"slot": slot, "cpattern": name}
    # Fewer of the model's tosses are the first of the same scenes, and fewer lobs the
    # steepest of the same: a subset of the candidates.
    orders = {
        n: playbook.playbook_candidates(slot, name, seed, n, n) for n in {n for n, _ in schedules}
    }
    outcomes: dict[tuple, bool] = {}

    def toss(base: int, scene: int, action: tuple[int, ...]) -> bool:
        key = (base, scene, action)
        if key not in outcomes:
            state = np.random.SeedSequence([seed, base, *slot, index, scene]).generate_state(1)
            env.reset(seed=int(state[0]), options=options)
            outcomes[key] = bool(env.step(np.asarray(action))[4]["success"])
        return outcomes[key]

    rates, costs = [], []
    for n_candidates, rounds in schedules:
        order = orders[n_candidates]
        landed = {a: [] for a in order}
        alive, scene, cost = list(order), 0, 0
        for n_scenes, keep in rounds:
            for i in range(scene, scene + n_scenes):
                for action in alive:
                    landed[action].append(toss(SELECT, i, action))
            cost += n_scenes * len(alive)
            scene += n_scenes
            alive = sorted(alive, key=lambda a: -np.mean(landed[a]))[:keep]
        rates.append(float(np.mean([toss(HELD_OUT, j, alive[0]) for j in range(held_out)])))
        costs.append(cost)
    return rates, costs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", help="a model trained with the crowd ranker (the default)")
    parser.add_argument("--object", default="O1")
    parser.add_argument(
        "--schedules",
        nargs="+",
        default=["2,8/8,3/16,1", "2,8/8,3/48,1"],
        help="halving schedules, each [candidates:]scenes,kept/... (the first is the "
        "baseline; candidates: --candidates unless given)",
    )
    parser.add_argument("--held-out", type=int, default=48, help="held-out scenes per winner")
    parser.add_argument("--candidates", type=int, default=playbook.CANDIDATES)
    parser.add_argument("--n-jobs", type=int, default=2, help="worker processes")
    parser.add_argument("--seed", type=int, default=0, help="the candidates' and scenes' seed")
    args = parser.parse_args()
    try:
        if args.held_out < 1 or args.candidates < 1 or args.n_jobs < 1:
            raise UsageError(
                f"--held-out {args.held_out}, --candidates {args.candidates}, "
                f"--n-jobs {args.n_jobs}: must be >= 1"
            )
        schedules = [parse_schedule(s, args.candidates) for s in args.schedules]
        obj = get_object(args.object)
        if getattr(load_toss_model(args.model).q_net, "crowd", None) is None:
            raise UsageError(f"{args.model}: not a crowd model (train it with a crowd stage)")
    except UsageError as err:
        parser.exit(2, f"playbook_rounds.py: {err}\n")
    # Every toss starts from its own seeded reset.
    kwargs = playbook.scene_kwargs({"object_name": obj.name}, episode_length=2)
    jobs = [
        (slot, p.name, args.seed, schedules, args.held_out) for slot, p in playbook.combinations()
    ]
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(
        args.n_jobs, initializer=playbook.init_worker, initargs=(args.model, kwargs)
    ) as pool:
        results = list(pool.imap(score, jobs))
    rates = np.array([r for r, _ in results])
    costs = np.array([c for _, c in results]).sum(axis=0)
    print(f"{obj.name}: {len(jobs)} combinations, {args.held_out} held-out scenes per winner")
    for k, text in enumerate(args.schedules):
        diff = rates[:, k] - rates[:, 0]
        error = diff.std(ddof=1) / np.sqrt(len(diff)) if len(diff) > 1 else 0.0
        print(
            f"{text:>16}: held-out {100 * rates[:, k].mean():5.1f}%  vs first "
            f"{100 * diff.mean():+5.1f} +- {100 * error:.1f} points  tosses {costs[k]}"
        )


if __name__ == "__main__":
    main()
