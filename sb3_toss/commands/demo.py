"""``sb3-toss demo``: toss a few boxes with random actions, print outcomes, save a picture."""

from __future__ import annotations

import argparse
from pathlib import Path

from sb3_toss.errors import UsageError

from .pt_table import check_output


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="toss a few boxes with random actions and save a picture")
    p.add_argument("--object", default="O1", help="O1-O3 or U1-U3 (default O1)")
    p.add_argument("--tosses", type=int, default=5, help="number of tosses (default 5)")
    p.add_argument("--cpattern", default=None, help="C-pattern of the target slot, e.g. C3F1M2")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="demo.png", help="picture of the scene (PNG)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sb3_toss.envs.toss_env import TossEnv

    if not 1 <= args.tosses <= 1000:
        raise UsageError(f"--tosses {args.tosses}: must be 1 to 1000")
    if args.seed < 0:
        raise UsageError(f"--seed {args.seed}: must be 0 or more")
    check_output(args.out, "--out", (".png",))
    env = TossEnv(object_name=args.object, cpattern=args.cpattern, render_mode="rgb_array")
    try:
        env.reset(seed=args.seed, options=None)
        env.action_space.seed(args.seed)
        print(
            f"{'#':>2} {'C-pattern':9} {'slot':7} {'released':8} {'d_x':>6} {'d_y':>6} "
            f"{'d_z':>5} {'in slot':7} {'reward':>7}"
        )
        frame = None
        for i in range(args.tosses):
            _, reward, _, _, info = env.step(env.action_space.sample())
            print(
                f"{i + 1:>2} {info['cpattern']:9} {str(info['slot']):7} {str(info['released']):8} "
                f"{info['d_x']:6.3f} {info['d_y']:6.3f} {info['d_z']:5.2f} "
                f"{str(info['in_slot']):7} {reward:7.3f}"
            )
            frame = env.render()
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        plt.imsave(out, frame)
        print(f"scene after the last toss: {out}")
    finally:
        env.close()
    return 0
