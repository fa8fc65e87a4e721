"""
Does the screen of training's searches choose what the full search does?

For observations of Toss-v0 (resets with half the further slots filled, so the eight cells
hold boxes too), a trained critic's training-time search is run with the screen (a rough
pass over every start: bfloat16 on a CPU with native bfloat16, else the ensemble's first
critic alone; the full values of its best :data:`~sb3_toss.bdqn.policies.SCREEN_KEEP`) and
without it: the share of identical greedy actions, the mean value the screened choice gives
up against the full one's, the share of the crowd ranker's ``k`` proposals the two share,
and the time per search of two observations (``--threads``, one by default).

Usage::

    python benchmarks/search_screen.py report/seed0/runs/O1/model.zip --observations 200
"""

import argparse
import time

import gymnasium as gym
import numpy as np
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.bdqn import policies
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model


def observations(model, obj: str, n: int, seed: int) -> th.Tensor:
    """``n`` observations from seeded resets, in the model's own observation shape."""
    env = gym.make(
        "sb3_toss/Toss-v0",
        object_name=obj,
        observe_neighbours=model.observation_space.shape[0] > 6,
        fill=0.5,
    )
    obs = [env.reset(seed=seed + i)[0] for i in range(n)]
    env.close()
    return th.as_tensor(np.array(obs))


def searches(q_net, obs: th.Tensor, screen: bool) -> tuple[list, list, float]:
    """Greedy actions and proposals, two observations at a time, and seconds per search."""
    keep = policies.SCREEN_KEEP
    if not screen:
        policies.SCREEN_KEEP = 1 << 30  # more than any search's starts: no screen
    greedy, proposals, elapsed = [], [], 0.0
    try:
        with th.no_grad():
            for i in range(0, len(obs), 2):
                start = time.perf_counter()
                greedy.append(q_net.critic_greedy(obs[i : i + 2]))
                elapsed += time.perf_counter() - start
                if q_net.crowd is not None:
                    proposals.append(q_net.crowd_proposals(obs[i : i + 2], screen=True))
    finally:
        policies.SCREEN_KEEP = keep
    return greedy, proposals, elapsed / max(len(greedy), 1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", help="a Toss-v0 critic model (.zip)")
    parser.add_argument("--object", default="O1", help="the box it tosses (default O1)")
    parser.add_argument("--observations", type=int, default=200)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1)")
    args = parser.parse_args()
    if args.observations < 2:
        parser.error(f"--observations {args.observations}: need at least 2")
    if args.threads < 1:
        parser.error(f"--threads {args.threads}: need at least 1")
    try:
        model = load_toss_model(args.model)
    except UsageError as exc:
        parser.error(str(exc))
    q_net = model.q_net
    if q_net.head != "critic":
        parser.error(f"{args.model}: not a critic (head {q_net.head!r})")
    if not policies.FAST_BFLOAT16 and len(q_net.more_critics) == 0:
        parser.error(f"{args.model}: one critic and no native bfloat16: nothing is screened")
    rough = "bfloat16" if policies.FAST_BFLOAT16 else "the first critic"
    th.set_num_threads(args.threads)
    obs = observations(model, args.object, args.observations, args.seed)
    searches(q_net, obs[:2], True)  # warm-up: the first bfloat16 pass builds kernels
    full, full_props, full_time = searches(q_net, obs, False)
    screened, props, screened_time = searches(q_net, obs, True)
    same = np.mean(
        [(a == b).all(dim=1).float().mean().item() for a, b in zip(full, screened, strict=True)]
    )
    with th.no_grad():
        lost = q_net.critic_values(obs, th.cat(full)) - q_net.critic_values(obs, th.cat(screened))
    print(f"{len(obs)} observations, rough pass {rough}: greedy action the same in {same:.1%}")
    print(f"value given up by the screened choice: mean {lost.mean():.4f}, max {lost.max():.4f}")
    if props:
        shared = [
            len({tuple(r) for r in a[j].tolist()} & {tuple(r) for r in b[j].tolist()}) / a.shape[1]
            for a, b in zip(full_props, props, strict=True)
            for j in range(a.shape[0])
        ]
        print(f"crowd proposals shared: {np.mean(shared):.1%}")
    print(
        f"search of 2 observations: {1000 * full_time:.1f} ms full, "
        f"{1000 * screened_time:.1f} ms screened ({screened_time / full_time:.2f}x)"
    )


if __name__ == "__main__":
    main()
