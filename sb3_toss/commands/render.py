"""``sb3-toss render``: a GIF of one toss, so a person can watch it."""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_toss.errors import UsageError

from .pt_table import add_arm_option, add_trust_option, check_output, model_loader


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="write a GIF of one toss (learned or random)")
    p.add_argument("--model", default=None, help="BranchingDQN .zip (default: a random toss)")
    p.add_argument("--object", default="O1", help="object (default O1)")
    p.add_argument("--cpattern", default="C3F1M2", help="C-pattern of the target slot")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--fps", type=int, default=20, help="frames per second of simulated time")
    p.add_argument("--out", default="toss.gif", help="output GIF")
    add_trust_option(p)
    add_arm_option(
        p, "robot to watch: the full arm (default) or the fast toss's hand alone", "full"
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from sb3_toss.objects import get_object
    from sb3_toss.patterns import parse_cpattern

    get_object(args.object)
    parse_cpattern(args.cpattern)
    if not 1 <= args.fps <= 1000:
        raise UsageError(f"--fps {args.fps}: must be 1 to 1000")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be 0 or more")
    check_output(args.out, "--out", (".gif",))

    from PIL import Image

    from sb3_toss.envs.toss import execute_toss
    from sb3_toss.envs.toss_env import TossEnv, action_to_angles, observes_neighbours

    model = None
    if args.model is not None:
        from sb3_toss.envs.arrangement import check_model
        from sb3_toss.models import check_trained_object

        model = model_loader(args)(args.model)
        check_model(model, args.model)
        check_trained_object(model, get_object(args.object).name, args.model)
    # A model with a crowd ranker (the default run's) reads the boxes around the slot.
    env = TossEnv(
        object_name=args.object,
        cpattern=args.cpattern,
        arm=args.arm,
        observe_neighbours=observes_neighbours(model),
    )
    try:
        obs, info = env.reset(seed=args.seed)
        if model is not None:
            action, _ = model.predict(obs, deterministic=True)
        else:
            env.action_space.seed(args.seed)
            action = env.action_space.sample()
        world = env.world
        every = max(1, round(1.0 / (args.fps * world.sim.timestep)))
        frames: list[Image.Image] = []

        def grab(k: int) -> None:
            if k % every == 0:
                rgb, _, _ = world.sim.camera(
                    eye=(-0.5, -1.0, 1.2), target=(0.45, 0.0, 0.4), width=320, height=240
                )
                frames.append(Image.fromarray(rgb))

        slot, occupancy, grasp = env.task
        neighbours = world.reset(occupancy)
        grab(0)  # the scene before the swing (all there is of one refused before it starts)
        outcome = execute_toss(
            world, slot, grasp, *action_to_angles(action), neighbours, on_step=grab
        )
    finally:
        env.close()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(out, save_all=True, append_images=frames[1:], duration=1000 // args.fps, loop=0)
    print(
        f"{info['cpattern']} slot {info['slot']}: released={outcome.released} "
        f"in_slot={outcome.in_slot} success={outcome.success} "
        f"d_x={outcome.d_x:.3f} d_y={outcome.d_y:.3f}"
        + (f" ({outcome.failure})" if outcome.failure else "")
    )
    print(f"{len(frames)} frames -> {out}")
    return 0
