"""
Is a toss among boxes missing from the action grid, or does the tosser choose the wrong one?
In each of the determinator's scenes (``sb3-toss pt-table``'s, half the further slots
filled) with its grasp, the landing critic's K best actions by its own value and K random
aimed starts are each tossed in that very scene.

Printed per C-pattern: the critic's own best action's in-slot share (a crowd ranker's
choice is not asked), the share of scenes where one of the critic's best 4 / best K lands
in the slot, the mean over those K, and the same for K random aimed starts (actions whose
ballistic landing is at the target).

Usage::

    python benchmarks/best_of_k.py report/seed0/runs/O1/model.zip --object O1 \\
        --patterns C1F1M0 C2F1M1 C3F1M2 C4F2M2 C5F3M2 --k 32 --scenes 20
"""

import numpy as np
import torch as th
from crowded_scenes import scene_inputs, scene_parser

from sb3_toss.commands.pt_table import PT_TABLE_SEED
from sb3_toss.envs.arrangement import evaluation_set
from sb3_toss.envs.scene import World
from sb3_toss.envs.toss import execute_toss
from sb3_toss.envs.toss_env import action_to_angles, make_observation, observes_neighbours

POOL = 2048  # aimed starts the critic ranks, as many as its search tries


def main() -> None:
    parser = scene_parser(
        __doc__,
        "a Toss-v0 landing-critic model (.zip), target-conditioned",
        ["C1F1M0", "C3F1M2", "C4F2M2"],
    )
    parser.add_argument("--k", type=int, default=32, help="actions tossed per scene and kind")
    parser.add_argument("--scenes", type=int, default=20, help="scenes per C-pattern")
    args = parser.parse_args()
    if args.k < 4 or args.scenes < 1:
        parser.error(f"--k {args.k} must be at least 4 and --scenes {args.scenes} at least 1")
    patterns, obj, model = scene_inputs(parser, args)
    q_net = model.q_net
    if model.observation_space.shape == (4,) or getattr(q_net, "landing", None) is None:
        parser.error(f"{args.model}: not a target-conditioned landing critic")
    seeing = observes_neighbours(model)
    th.set_num_threads(1)
    generator = th.Generator().manual_seed(args.seed)
    start = np.asarray(q_net.action_start)
    world = World(obj, arm="hand")

    def toss(env, grasp, bins: np.ndarray) -> bool:
        neighbours = world.reset(env.occupancy)
        angles = action_to_angles(bins + start)
        return execute_toss(world, env.slot, grasp, *angles, neighbours).in_slot

    for pattern in patterns:
        rows = []
        for env in evaluation_set(obj, args.scenes, PT_TABLE_SEED + args.seed, patterns=[pattern]):
            grasp = env.grasp_for(obj, 0)
            occupancy = env.occupancy if seeing else None
            obs = make_observation(grasp, obj, world.grid, env.slot, False, occupancy)
            obs = th.as_tensor(obs[None])
            with th.no_grad():
                features = q_net.extract_features(obs, q_net.features_extractor)
                pool = q_net.starts_module(features, POOL)
                values = q_net.critic_values(obs.expand(pool.shape[1], -1), pool[0])
                order = th.argsort(values, descending=True)
                best = pool[0, order[: args.k]].numpy()
                chosen = th.randperm(pool.shape[1], generator=generator)[: args.k]
                aimed = pool[0, chosen].numpy()
            hits = [toss(env, grasp, a) for a in best]
            random_hits = [toss(env, grasp, a) for a in aimed]
            rows.append(
                (hits[0], any(hits[:4]), any(hits), np.mean(hits))
                + (any(random_hits), np.mean(random_hits))
            )
        r = np.mean(rows, axis=0)
        print(
            f"{pattern.name}: greedy {r[0]:.0%}, one of the best 4 {r[1]:.0%}, one of the best "
            f"{args.k} {r[2]:.0%} (mean {r[3]:.0%}), one of {args.k} random aimed {r[4]:.0%} "
            f"(mean {r[5]:.0%}), {args.scenes} scenes",
            flush=True,
        )
    world.close()


if __name__ == "__main__":
    main()
