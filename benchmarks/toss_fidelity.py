"""
The fast toss against the full arm: the same seeded tosses in both simulations, compared.

Each toss is drawn once, from its own seed: the scene (C-pattern, slot and neighbours) and
the grasp by ``Toss-v0``'s reset, the action uniformly from the action space. Both
``Toss-v0(arm="hand")`` and ``Toss-v0(arm="full")`` then toss it. Compared:

- the box at release (its centre and velocity as the gripper opens), toss by toss, on the
  tosses that did not slip in either: the relative position error is the distance between
  the two release points over the box's distance from the arm's base, the relative velocity
  error the norm of the difference over the full arm's speed. Goal: mean within 2%;
- the release outcome (success, or which failure), toss by toss: goal >= 97% the same;
- the distributions of landing distance from the target, roll and yaw over released tosses
  (two-sample Kolmogorov-Smirnov, goal p > 0.01 each), and the in-slot rates (goal within
  2 points).

Usage::

    python benchmarks/toss_fidelity.py --tosses 1000 --object O1 --seed 0
"""

import argparse
import math
import time

import gymnasium as gym
import numpy as np
from scipy.stats import ks_2samp

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.envs.scene import PEDESTAL_HEIGHT
from sb3_toss.envs.toss import PATH_BLOCKED
from sb3_toss.objects import get_object

GOAL_RELEASE_ERROR = 0.02
GOAL_OUTCOME_AGREEMENT = 0.97
GOAL_KS_P = 0.01
GOAL_IN_SLOT_POINTS = 2.0


def run(
    arm: str, object_name: str, tosses: int, seed: int, hand_mass: float | None = None
) -> tuple[list[dict], float]:
    """``tosses`` seeded tosses in one simulation; their info dicts and the CPU seconds."""
    env = gym.make("sb3_toss/Toss-v0", object_name=object_name, arm=arm)
    if hand_mass is not None and arm == "hand":
        env.unwrapped.world.arm.part_mass = hand_mass
    space = env.action_space
    infos = []
    t0 = time.process_time()
    try:
        for i in range(tosses):
            env.reset(seed=seed * 1_000_003 + i)
            space.seed(seed * 1_000_003 + i)
            _, _, _, _, info = env.step(space.sample())
            infos.append(info)
    finally:
        env.close()
    return infos, time.process_time() - t0


def release(info: dict) -> tuple[np.ndarray, np.ndarray]:
    pos = np.array([info[f"release_{a}"] for a in "xyz"])
    vel = np.array([info[f"release_v{a}"] for a in "xyz"])
    return pos, vel


def outcome(info: dict) -> str:
    return "released" if info["released"] else info["failure"]


def compare(hand: list[dict], full: list[dict]) -> dict:
    """Every figure of the comparison."""
    base = np.array([0.0, 0.0, PEDESTAL_HEIGHT])
    pos_err, vel_err = [], []
    for h, f in zip(hand, full, strict=True):
        if "slipped" in h["failure"] or "slipped" in f["failure"]:
            continue  # a slipping box has no release state to compare
        if PATH_BLOCKED in (h["failure"], f["failure"]):
            continue  # nor has a swing refused before it started
        (ph, vh), (pf, vf) = release(h), release(f)
        pos_err.append(np.linalg.norm(ph - pf) / np.linalg.norm(pf - base))
        vel_err.append(np.linalg.norm(vh - vf) / max(np.linalg.norm(vf), 1e-9))
    same = [outcome(h) == outcome(f) for h, f in zip(hand, full, strict=True)]
    result = {
        "n": len(hand),
        "n_release_compared": len(pos_err),
        "pos_err": np.asarray(pos_err),
        "vel_err": np.asarray(vel_err),
        "outcome_agreement": float(np.mean(same)),
        "outcomes": {
            name: (
                sum(outcome(h) == name for h in hand),
                sum(outcome(f) == name for f in full),
            )
            for name in sorted({outcome(i) for i in hand + full})
        },
        "in_slot": (
            100.0 * np.mean([h["in_slot"] for h in hand]),
            100.0 * np.mean([f["in_slot"] for f in full]),
        ),
        "ks": {},
    }
    for key in ("distance", "theta_roll", "theta_yaw"):
        a = [h[key] for h in hand if h["released"] and math.isfinite(h[key])]
        b = [f[key] for f in full if f["released"] and math.isfinite(f[key])]
        stat = ks_2samp(a, b)
        result["ks"][key] = (np.median(a), np.median(b), float(stat.statistic), float(stat.pvalue))
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--tosses", type=int, default=1000, help="tosses (default 1000)")
    parser.add_argument("--object", default="O1", help="O1-O3 or U1-U3 (default O1)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--hand-mass", type=float, default=None, help="kg per driven part of the hand (2)"
    )
    args = parser.parse_args()
    if args.tosses < 1:
        parser.error(f"--tosses {args.tosses}: must be at least 1")
    if args.seed < 0:
        parser.error(f"--seed {args.seed}: must be at least 0")
    if args.hand_mass is not None and not args.hand_mass > 0:
        parser.error(f"--hand-mass {args.hand_mass}: must be positive")
    try:
        get_object(args.object)  # a bad name fails here, before anything runs
    except ValueError as exc:
        parser.error(str(exc))

    hand, t_hand = run("hand", args.object, args.tosses, args.seed, args.hand_mass)
    full, t_full = run("full", args.object, args.tosses, args.seed)
    r = compare(hand, full)

    print(
        f"Fast toss (arm=hand) against the full arm (arm=full): object {args.object}, "
        f"{r['n']} seeded tosses, seed {args.seed}"
    )
    print(f"CPU time: hand {t_hand:.1f} s, full {t_full:.1f} s ({t_full / t_hand:.2f}x)")
    print()
    rows = []

    def row(name: str, value: str, goal: str, ok: bool) -> None:
        rows.append((name, value, goal, "pass" if ok else "FAIL"))

    for key, label in (("pos_err", "release position"), ("vel_err", "release velocity")):
        e = r[key]
        row(
            f"{label} error (mean; median, p90)",
            f"{e.mean():.2%} ({np.median(e):.2%}, {np.percentile(e, 90):.2%})",
            f"mean <= {GOAL_RELEASE_ERROR:.0%}",
            e.mean() <= GOAL_RELEASE_ERROR,
        )
    row(
        "release outcome agrees",
        f"{r['outcome_agreement']:.1%}",
        f">= {GOAL_OUTCOME_AGREEMENT:.0%}",
        r["outcome_agreement"] >= GOAL_OUTCOME_AGREEMENT,
    )
    for key, label in (
        ("distance", "landing distance [m]"),
        ("theta_roll", "roll [deg]"),
        ("theta_yaw", "yaw [deg]"),
    ):
        med_h, med_f, stat, p = r["ks"][key]
        row(
            f"{label}: median hand / full, KS p",
            f"{med_h:.3f} / {med_f:.3f}, p = {p:.3f}",
            f"p > {GOAL_KS_P}",
            p > GOAL_KS_P,
        )
    h_slot, f_slot = r["in_slot"]
    row(
        "in slot: hand / full",
        f"{h_slot:.1f}% / {f_slot:.1f}%",
        f"within {GOAL_IN_SLOT_POINTS:.0f} points",
        abs(h_slot - f_slot) <= GOAL_IN_SLOT_POINTS,
    )
    widths = [max(len(x[i]) for x in rows) for i in range(4)]
    header = ("measure", "value", "goal", "")
    widths = [max(w, len(h)) for w, h in zip(widths, header, strict=True)]
    print(" | ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)))
    print("-|-".join("-" * w for w in widths))
    for x in rows:
        print(" | ".join(v.ljust(w) for v, w in zip(x, widths, strict=True)))
    print()
    print(f"release states compared: {r['n_release_compared']} (tosses that slipped in neither)")
    print("release outcomes (hand / full):")
    for name, (nh, nf) in r["outcomes"].items():
        print(f"  {name:<28} {nh:5d} / {nf:5d}")
    passed = all(x[3] == "pass" for x in rows)
    print()
    print("fidelity goals: " + ("all met" if passed else "NOT all met"))


if __name__ == "__main__":
    main()
