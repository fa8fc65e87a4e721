"""
Toss accuracy of a trained model: the share of greedy tosses upright in their slot.

Target-conditioned models toss ``--per-slot`` times at every slot of the 4 x 5 grid with no
neighbouring boxes (C1F1M0 inside, C2F2M0 along one wall, C3F3M0 in a corner); printed per
slot (a 4 x 5 table, row 0 nearest the arm), per row and in all, then the share that would
also have missed a box standing at every neighbour's centre, the share that slipped in
the hand before release, and how many released boxes tumbled (rolled over by more than
60 degrees before they came to rest) and how often those and the others landed. Models trained with the
paper's 4-value state toss ``--tosses`` times at their one slot in C1F1M0. Every toss has a
fresh random grasp; the physics is the training's (``--arm``).

Usage::

    python benchmarks/toss_accuracy.py runs/O1-seed0/model.zip --per-slot 15
    python benchmarks/toss_accuracy.py runs/O1-paper/model.zip --tosses 300
    python benchmarks/toss_accuracy.py runs/O1-seed0/model.zip --act-candidates 16384 \
        --act-sweeps 3
"""

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch as th

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.accuracy import TUMBLE_DEG, slot_accuracy
from sb3_toss.models import load_toss_model


def run_config(model_path: Path) -> dict:
    """The training config beside the model (object, state, arm), if there is one."""
    config = model_path.parent / "config.json"
    return json.loads(config.read_text()) if config.exists() else {}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("model", help="a trained model .zip")
    parser.add_argument("--per-slot", type=int, default=15, help="tosses per slot")
    parser.add_argument("--tosses", type=int, default=300, help="tosses (paper state)")
    parser.add_argument("--object", default=None, help="object (default: the run's)")
    parser.add_argument("--arm", choices=("hand", "full"), default=None)
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument(
        "--act-candidates", type=int, default=None, help="critic: search starts when acting"
    )
    parser.add_argument(
        "--act-sweeps", type=int, default=None, help="critic: search sweeps when acting"
    )
    args = parser.parse_args()
    if args.per_slot < 1 or args.tosses < 1:
        parser.error("--per-slot and --tosses must be at least 1")
    path = Path(args.model)
    if not path.is_file():
        parser.error(f"model {path}: no such file")
    th.set_num_threads(1)
    config = run_config(path)
    kwargs = {
        "paper_state": bool(config.get("paper_state", False)),
        "arm": args.arm or config.get("arm", "hand"),
    }
    if config.get("size_mm") and args.object is None:
        kwargs["size_mm"] = tuple(config["size_mm"])
    else:
        kwargs["object_name"] = args.object or config.get("object_name", "O1")
    try:
        model = load_toss_model(path)  # nothing in the file is unpickled
        if args.act_candidates is not None or args.act_sweeps is not None:
            model.q_net.set_act_search(args.act_candidates, args.act_sweeps)
        t0 = time.perf_counter()
        per_slot = args.tosses if kwargs["paper_state"] else args.per_slot
        table = slot_accuracy(model, kwargs, per_slot, args.seed)
    except (ValueError, KeyError, OSError) as exc:  # a bad object or a file that is no model
        parser.error(f"{path}: {exc}")
    hits, tosses = np.zeros((4, 5)), np.zeros((4, 5))
    for row in table.itertuples():
        hits[row.row, row.col], tosses[row.row, row.col] = row.in_slot, row.tosses
    label = kwargs.get("object_name") or "box " + "x".join(f"{v:g}" for v in kwargs["size_mm"])
    print(f"{path}: {label}, {kwargs['arm']}, {int(tosses.sum())} greedy tosses")
    if kwargs["paper_state"]:
        row = table.iloc[0]
        print(f"slot ({row.row}, {row.col}) (C1F1M0): {row.in_slot / row.tosses:.1%} in slot")
    else:
        rate = hits / tosses
        print("in slot per slot (row 0 nearest the arm):")
        for r in range(4):
            print(f"  row {r}: " + " ".join(f"{v:6.1%}" for v in rate[r]))
        for r in range(4):
            print(f"row {r}: {hits[r].sum() / tosses[r].sum():.1%}")
        print(f"all slots: {hits.sum() / tosses.sum():.1%}")
    n = table["tosses"].sum()
    # Fits: clear of a box standing at every neighbour's centre, as among boxes it must be.
    print(
        f"of all tosses: {table['fits'].sum() / n:.1%} in slot and clear of a box at every "
        f"neighbour's centre, {table['slipped'].sum() / n:.1%} slipped in the hand"
    )
    # A box can come to rest in its slot without a clean release (it did not travel forward
    # from the gripper), so the calm ones' share counts the released tosses alone.
    released, released_in, tumbled, tumbled_in = (
        table[c].sum() for c in ("released", "released_in", "tumbled", "tumbled_in")
    )
    if tumbled < released:
        calm_in = (released_in - tumbled_in) / (released - tumbled)
        print(
            f"{tumbled / released:.1%} of the released tosses tumbled (rolled over "
            f"{TUMBLE_DEG:.0f} deg before rest) and landed {tumbled_in / max(tumbled, 1):.1%} "
            f"of the time, the others {calm_in:.1%}"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
