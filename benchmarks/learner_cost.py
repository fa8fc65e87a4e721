"""
What the learner costs per training step of the default landing critic, before and after
the cheaper step. A gradient step (batch 64, one thread, as while the simulators toss): the
members' losses one by one and Adam's for-loop update, against the stacked losses and the
fused update. A training search of two observations (``--threads``, two by default, as
``sb3-toss train --n-envs 2`` has): every one of 2,048 starts with every critic, against the
default's screened search of its 1,024 starts. Both in the same process, on a replay buffer
of ``--tosses`` real tosses of O1; the median of ``--repeats``.

Usage::

    python benchmarks/learner_cost.py --tosses 400 --steps 100 --repeats 5
"""

import argparse
import statistics
import time

import numpy as np
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.bdqn import policies
from sb3_toss.training import TrainConfig, build_model, make_vec_env


def one_by_one(model):
    """The landing loss as the sum of each member's own (the step before)."""

    def loss(data, discounts):
        indices = data.actions.long() - model.q_net.action_start
        outs, prior = model.q_net.all_landing_outputs(data.observations, indices)
        return sum(model._member_landing_loss(out, prior, data.landings) for out in outs)

    return loss


def gradient_step_ms(model, steps: int, repeats: int) -> float:
    th.set_num_threads(1)
    model._train(5, 64)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        model._train(steps, 64)
        times.append(1000 * (time.perf_counter() - start) / steps)
    return statistics.median(times)


def search_ms(model, obs: th.Tensor, before: bool, threads: int, repeats: int) -> float:
    """Milliseconds per training search: before, 2,048 starts unscreened; else the model's."""
    th.set_num_threads(threads)
    q_net, keep = model.q_net, policies.SCREEN_KEEP
    candidates = 2048 if before else None
    if before:
        policies.SCREEN_KEEP = 1 << 30  # more than any search's starts: no screen
    try:
        with th.no_grad():
            q_net.critic_greedy(obs, candidates, acting=False)
            times = []
            for _ in range(repeats):
                start = time.perf_counter()
                for _ in range(20):
                    q_net.critic_greedy(obs, candidates, acting=False)
                times.append(1000 * (time.perf_counter() - start) / 20)
    finally:
        policies.SCREEN_KEEP = keep
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=400, help="tosses in the buffer (400)")
    parser.add_argument("--steps", type=int, default=100, help="gradient steps per repeat")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2, help="torch threads of the search")
    args = parser.parse_args()
    for name in ("tosses", "steps", "repeats", "threads"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} {getattr(args, name)}: need at least 1")
    if args.tosses < 64:
        parser.error(f"--tosses {args.tosses}: need at least one minibatch (64)")

    config = TrainConfig(object_name="O1", n_envs=1, seed=0)
    env = make_vec_env(config, "main")
    model = build_model(config, env)
    model.learning_starts = 1 << 30  # collect only
    model.learn(args.tosses, progress_bar=False)
    obs = th.as_tensor(np.stack([env.envs[0].reset(seed=i)[0] for i in range(2)]))

    fused = model.policy.optimizer
    stacked = model._landing_loss
    parameters = list(model.policy.parameters())
    model.policy.optimizer = th.optim.Adam(parameters, lr=fused.defaults["lr"])
    model._landing_loss = one_by_one(model)
    before = gradient_step_ms(model, args.steps, args.repeats)
    model.policy.optimizer, model._landing_loss = fused, stacked
    after = gradient_step_ms(model, args.steps, args.repeats)
    full = search_ms(model, obs, True, args.threads, args.repeats)
    screened = search_ms(model, obs, False, args.threads, args.repeats)
    env.close()

    rough = "bfloat16" if policies.FAST_BFLOAT16 else "first critic"
    print(f"gradient step (batch 64, 1 thread): {before:.2f} ms one by one, Adam's loop; "
          f"{after:.2f} ms stacked, fused ({after / before:.2f}x)")  # fmt: skip
    print(f"training search (2 observations, {args.threads} threads): {full:.2f} ms for 2,048 "
          f"starts in full; {screened:.2f} ms for {model.q_net.candidates} screened by the "
          f"{rough} ({screened / full:.2f}x)")  # fmt: skip
    step_before, step_after = full + 2 * before, screened + 2 * after
    print(f"learner per step of two tosses: {step_before:.1f} ms -> {step_after:.1f} ms "
          f"({step_after / step_before:.2f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
