"""
The seeing critic, trained in the empty container, then trained on among boxes.

Start from a run trained with ``--set observe_neighbours=true`` (the critic reads the eight
cells around the target; in the empty container they hold no box). Its weights go on
learning in scenes of the 12 C-patterns with half the further slots filled (``--fill``),
epsilon from ``--eps`` to 0.05 over half the tosses, and the model is saved after each of
``--tosses``. Score each with ``sb3-toss pt-table`` (among boxes) and
``benchmarks/toss_accuracy.py`` (the empty container), as the README does.

Usage::

    sb3-toss train --object O1 --n-envs 2 --set observe_neighbours=true --run-dir runs/see0
    python benchmarks/crowd_finetune.py runs/see0 runs/see0-ft --tosses 3000 6000 12000
"""

import argparse
import time
from dataclasses import replace
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback

from sb3_toss.errors import UsageError
from sb3_toss.training import TrainConfig, build_model, make_vec_env


class SaveAt(BaseCallback):
    """Save the model once it has tossed each of ``marks`` times."""

    def __init__(self, marks: list[int], out: Path) -> None:
        super().__init__()
        self.marks, self.out, self.t0 = sorted(marks), out, time.time()

    def _on_step(self) -> bool:
        while self.marks and self.num_timesteps >= self.marks[0]:
            n = self.marks.pop(0)
            self.model.save(self.out / f"model_{n}.zip")
            print(f"{n} tosses among boxes: {time.time() - self.t0:.0f} s", flush=True)
        return True


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("run", help="a run folder trained with observe_neighbours=true")
    parser.add_argument("out", help="folder for the models")
    parser.add_argument("--tosses", type=int, nargs="+", default=[6000])
    parser.add_argument("--eps", type=float, default=0.3, help="initial epsilon")
    parser.add_argument("--fill", type=float, default=0.5)
    args = parser.parse_args()
    run, out = Path(args.run), Path(args.out)
    try:
        config = TrainConfig.load(run / "config.json")
        if not config.observe_neighbours or not (run / "model.zip").is_file():
            raise UsageError(f"{run}: needs a finished run with observe_neighbours=true")
        if min(args.tosses) < 1 or not 0.0 <= args.eps <= 1.0 or not 0.0 <= args.fill <= 1.0:
            raise UsageError(f"--tosses {args.tosses}, --eps {args.eps}, --fill {args.fill}")
        tuned = replace(
            config,
            neighbours=True,
            fill=args.fill,
            exploration_initial_eps=args.eps,
            exploration_fraction=0.5,
        )
    except UsageError as err:
        parser.exit(2, f"crowd_finetune.py: {err}\n")
    out.mkdir(parents=True, exist_ok=True)
    env = make_vec_env(tuned, "main", seed_offset=2000)
    model = build_model(tuned, env, stage="main")
    model.set_parameters(str(run / "model.zip"), exact_match=True, device="cpu")
    model.learn(max(args.tosses), callback=SaveAt(args.tosses, out), progress_bar=False)
    env.close()


if __name__ == "__main__":
    main()
