"""
A fixed toss per slot against the model's own choice, where no box stands beside the slot.

For each of the 20 slots and its C-pattern of walls alone (C1F1M0, C2F2M0 or C3F3M0), the
playbook's halving (``sb3_toss.envs.playbook``: the model's 32 deterministic tosses and 32
steep lobs, rounds ``ROUNDS``) picks one toss in that pattern's scenes; then the picked toss
and the model's own deterministic toss are each tossed ``--per-slot`` times in fresh scenes
with fresh grasps. ``--fill 0.5`` fills half the slots beyond the target's sides, as
pt-table's scenes do (boxes at the slot's corners); ``--fill 0`` is the open container.
This is what decided the playbook's entries for boxes at the corners alone (``diagonal``):
with boxes at the corners the picked tosses land more often, in the open container they
do not, so the model keeps the open container. ``--model-candidate`` lets the model's own
choice compete in the halving, as the playbook's entries do (where it is kept, the picked
toss is the model's own), and ``--long`` runs the halving's longer rounds
(``LONG_ROUNDS``); in the open container, on four models, neither made the picks pay.

Usage::

    python benchmarks/walls_alone.py report/seed0/runs/O2/model.zip --fill 0.5
    python benchmarks/walls_alone.py report/seed0/runs/O2/model.zip --fill 0
    python benchmarks/walls_alone.py report/seed0/runs/O2/model.zip --fill 0 \
        --model-candidate --long
"""

import argparse
import json
from pathlib import Path

import numpy as np

from sb3_toss.envs import playbook
from sb3_toss.patterns import classify_slot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", type=Path, help="a model trained with the crowd ranker")
    parser.add_argument("--fill", type=float, default=0.5, help="share of further slots filled")
    parser.add_argument("--per-slot", type=int, default=30, help="tosses per slot and toss")
    parser.add_argument("--seed", type=int, default=11, help="the halving's seed")
    parser.add_argument(
        "--model-candidate",
        action="store_true",
        help="the model's own choice competes in the halving (as the playbook's model=True)",
    )
    parser.add_argument(
        "--long", action="store_true", help="the halving's longer rounds (LONG_ROUNDS)"
    )
    args = parser.parse_args()
    config = args.model.parent / "config.json"
    if not args.model.is_file() or not config.is_file():
        parser.exit(
            2, f"walls_alone.py: {args.model}: no such model, or no config.json beside it\n"
        )
    if not 0.0 <= args.fill <= 1.0 or args.per_slot < 1:
        parser.exit(2, f"walls_alone.py: --fill {args.fill} in [0, 1], --per-slot >= 1\n")
    try:
        saved = json.loads(config.read_text())
    except ValueError as exc:
        parser.exit(2, f"walls_alone.py: {config}: {exc}\n")
    try:
        kwargs = {
            "object_name": saved.get("object_name", "O1"),
            "size_mm": saved.get("size_mm"),  # a custom box's run: its size, not the name
            "neighbours": True,
            "fill": args.fill,
            "observe_neighbours": True,
            "episode_length": 100,
        }
        playbook.init_worker(str(args.model), kwargs)
    except (ValueError, KeyError, OSError) as exc:  # a file that is no model: names it
        parser.exit(2, f"walls_alone.py: {exc}\n")
    model, env = playbook._WORKER["model"], playbook._WORKER["env"]
    start = np.asarray(model.q_net.action_start)
    rows, cols = env.world.grid.rows, env.world.grid.cols
    own_total = picked_total = 0
    for r in range(rows):
        for c in range(cols):
            name = classify_slot(np.zeros((rows, cols), dtype=bool), r, c).name
            rounds = playbook.LONG_ROUNDS if args.long else playbook.ROUNDS
            job = ((r, c), name, args.seed, rounds, 32, 32, args.model_candidate)
            bins = playbook.choose(job)[3]
            # All -1: the model itself was kept, and it tosses its own choice.
            picked = None if (bins < 0).all() else bins + start
            env.reset(seed=int(1e6 + r * 10 + c))
            own = hits = 0
            options = {"slot": (r, c), "cpattern": name}
            for _ in range(args.per_slot):
                obs, _ = env.reset(options=options)
                action, _ = model.predict(obs, deterministic=True)
                own += bool(env.step(action)[4]["success"])
                obs, _ = env.reset(options=options)
                if picked is None:
                    action, _ = model.predict(obs, deterministic=True)
                else:
                    action = picked
                hits += bool(env.step(action)[4]["success"])
            own_total, picked_total = own_total + own, picked_total + hits
            kept = " (the model kept)" if picked is None else ""
            print(f"slot ({r}, {c}) {name}: model {own}, picked {hits} of {args.per_slot}{kept}")
    n = rows * cols * args.per_slot
    print(f"all slots: model {100 * own_total / n:.1f}%, picked {100 * picked_total / n:.1f}%")


if __name__ == "__main__":
    main()
