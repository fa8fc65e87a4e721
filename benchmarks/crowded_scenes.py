"""
Why PT lands fewer boxes among other boxes: a model's tosses into the determinator's scenes
(``sb3-toss pt-table``'s seeds) with the slots beyond the target's sides empty and half
filled, for given C-patterns: the share in slot, the share whose box touched another box,
and where the touched boxes stood relative to the target (rows, columns).

The touched boxes are read by wrapping ``Landing.outcome``, which receives the bodies the
flying box met.

Usage::

    python benchmarks/crowded_scenes.py report/seed0/runs/O1/model.zip --object O1 \\
        --patterns C1F1M0 C2F2M0 --per-pattern 40
"""

import argparse
import collections

import numpy as np
import torch as th

from sb3_toss.commands.pt_table import PT_TABLE_SEED
from sb3_toss.envs import toss as toss_module
from sb3_toss.envs.arrangement import Simulator, Tosser, evaluation_set
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.patterns import parse_cpattern


def scene_parser(doc: str, model_help: str, patterns: list[str]) -> argparse.ArgumentParser:
    """The arguments of a benchmark in the determinator's scenes: a model, an object, the
    C-patterns and pt-table's seed (``best_of_k.py`` shares them)."""
    parser = argparse.ArgumentParser(description=doc.strip().splitlines()[0])
    parser.add_argument("model", help=model_help)
    parser.add_argument("--object", default="O1")
    parser.add_argument("--patterns", nargs="+", default=patterns)
    parser.add_argument("--seed", type=int, default=0, help="pt-table's --seed")
    return parser


def scene_inputs(parser: argparse.ArgumentParser, args: argparse.Namespace) -> tuple:
    """The C-patterns, the object and the model the arguments name; bad ones exit 2."""
    try:
        patterns = [parse_cpattern(p) for p in args.patterns]
        return patterns, get_object(args.object), load_toss_model(args.model)
    except UsageError as exc:
        parser.error(str(exc))


def main() -> None:
    parser = scene_parser(__doc__, "a Toss-v0 model (.zip)", ["C1F1M0", "C2F2M0"])
    parser.add_argument("--per-pattern", type=int, default=40, help="tosses per C-pattern")
    args = parser.parse_args()
    if args.per_pattern < 1:
        parser.error(f"--per-pattern {args.per_pattern} must be at least 1")
    patterns, obj, model = scene_inputs(parser, args)
    th.set_num_threads(1)
    touched: list[tuple[int, int]] = []
    outcome = toss_module.Landing.outcome

    def recording(self, world, neighbours, bodies, *rest, **kw):
        touched.extend(slot for slot, body in neighbours.items() if body in bodies)
        return outcome(self, world, neighbours, bodies, *rest, **kw)

    toss_module.Landing.outcome = recording
    sim = Simulator(obj, Tosser({obj.name: model}), "hand")
    offsets: collections.Counter = collections.Counter()
    for pattern in patterns:
        for fill in (0.0, 0.5):
            envs = evaluation_set(
                obj, args.per_pattern, PT_TABLE_SEED + args.seed, fill=fill, patterns=[pattern]
            )
            hits, met = [], []
            for env in envs:
                touched.clear()
                hits.append(sim(env, "PT", 0).in_slot)
                met.append(bool(touched))
                if fill:
                    offsets.update((r - env.slot[0], c - env.slot[1]) for r, c in touched)
            hits_a, met_a = np.array(hits), np.array(met)
            when = f", in slot when touched {hits_a[met_a].mean():.0%}" if met_a.any() else ""
            print(
                f"{pattern.name} fill {fill}: in slot {hits_a.mean():.0%}, "
                f"touched a box {met_a.mean():.0%}{when} ({len(envs)} tosses)"
            )
    sim.close()
    total = sum(offsets.values())
    print("touched boxes beside the target (rows, columns from it), fill 0.5:")
    for offset, n in offsets.most_common(6):
        print(f"  {offset}: {n} ({n / max(total, 1):.0%})")


if __name__ == "__main__":
    main()
