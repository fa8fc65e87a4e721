"""
Learners compared online: train each on ``Toss-v0`` for a budget of tosses, score its greedy
tosses in physics.

Each variant is a set of ``BranchingDQN`` settings (below). ``--setting paper``: the
paper's 4-value state, one fixed slot, C1F1M0; scored on ``--eval`` greedy tosses in a row.
``--setting target``: the target-conditioned state over every slot and C-pattern, as
``sb3-toss train`` trains; scored on ``--per-slot`` greedy tosses at each of the 20 slots
with no neighbouring boxes (C1F1M0, C2F2M0 or C3F3M0 by the walls around the slot). One
env, no prior stage; training and scoring seeds follow ``--seeds``.

Usage::

    python benchmarks/online_learners.py --setting paper --steps 12000 --seeds 0 1 \\
        --variants critic-joint critic-joint-gamma critic
    python benchmarks/online_learners.py --setting target --steps 20000 --seeds 0 1 \\
        --variants critic critic-no-relabel
    python benchmarks/online_learners.py --models runs/models/landing-s0.zip --seeds 0 \\
        --pt-trials 20
"""

import argparse
import json
import time

import gymnasium as gym
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss import BranchingDQN
from sb3_toss.accuracy import slot_accuracy
from sb3_toss.envs.ballistic import aimed_starts_spec
from sb3_toss.envs.landing import LandingReplayBuffer
from sb3_toss.envs.relabel import RelabelReplayBuffer
from sb3_toss.errors import UsageError

CRITIC = {"policy_kwargs": {"head": "critic"}, "gamma": 0.0}
PER_FACTOR = {"branch_exploration": "independent", "exploration_fraction": 0.5}
#: The critic with the swing's ballistic landing as a further input (envs/ballistic.py)
BALLISTIC = {**CRITIC, "policy_kwargs": {"head": "critic", "action_features": "toss-ballistic"}}
#: name -> (BranchingDQN keyword arguments, share of minibatches relabelled)
VARIANTS: dict[str, tuple[dict, float]] = {
    "paper": ({}, 0.0),
    "critic-joint": (CRITIC, 0.0),
    "critic-joint-gamma": ({**CRITIC, "gamma": 0.8}, 0.0),
    "critic-joint-relabel": (CRITIC, 0.8),
    "critic-no-relabel": ({**CRITIC, **PER_FACTOR}, 0.0),
    "critic": ({**CRITIC, **PER_FACTOR}, 0.8),  # sb3-toss train's learner
    "critic-free-relabel": ({**CRITIC, **PER_FACTOR}, 0.8),
    "critic-batch256": ({**CRITIC, **PER_FACTOR, "batch_size": 256}, 0.8),
    "critic-search": (
        {
            **CRITIC,
            **PER_FACTOR,
            "policy_kwargs": {"head": "critic", "candidates": 8192, "sweeps": 3},
        },
        0.8,
    ),
    "critic-narrow": (
        {**CRITIC, **PER_FACTOR, "policy_kwargs": {"head": "critic", "candidates": 256}},
        0.8,
    ),
    "critic-ensemble": (
        {**CRITIC, **PER_FACTOR, "policy_kwargs": {"head": "critic", "n_critics": 2}},
        0.8,
    ),
    "critic-anchored": (
        {**CRITIC, **PER_FACTOR, "policy_kwargs": {"head": "critic", "anchors": 1024}},
        0.8,
    ),
    "critic-joint-anchored": (
        {**CRITIC, "policy_kwargs": {"head": "critic", "anchors": 1024}},
        0.0,
    ),
    # Learning rate falling linearly from 1e-3 to 1e-4 over the run (SB3 schedules take the
    # progress remaining, 1 -> 0).
    "critic-lrdecay": (
        {**CRITIC, **PER_FACTOR, "learning_rate": lambda p: 1e-4 + 9e-4 * p},
        0.8,
    ),
    "critic-joint-lrdecay": ({**CRITIC, "learning_rate": lambda p: 1e-4 + 9e-4 * p}, 0.0),
    # The ballistic landing of the swing as a further input (residual physics).
    "critic-physics": (
        {**BALLISTIC, **PER_FACTOR},
        0.8,
    ),
    "critic-joint-physics": (
        BALLISTIC,
        0.0,
    ),
    # A wider search, in training and acting.
    "critic-physics-search": (
        {
            **CRITIC,
            **PER_FACTOR,
            "policy_kwargs": {
                "head": "critic",
                "action_features": "toss-ballistic",
                "candidates": 16384,
                "sweeps": 3,
            },
        },
        0.8,
    ),
    # Search starts aimed at the target by the ballistic landing (spec added in train()),
    # in training and acting ...
    "critic-physics-aimed": (
        {**BALLISTIC, **PER_FACTOR},
        0.8,
    ),
    # ... from a quarter as many starts, a quarter of the search's cost ...
    "critic-physics-aimed512": (
        {
            **BALLISTIC,
            **PER_FACTOR,
            "policy_kwargs": {**BALLISTIC["policy_kwargs"], "candidates": 512},
        },
        0.8,
    ),
    "critic-physics-aimed128": (
        {
            **BALLISTIC,
            **PER_FACTOR,
            "policy_kwargs": {**BALLISTIC["policy_kwargs"], "candidates": 128},
        },
        0.8,
    ),
    # ... or when acting only (sb3-toss train's default): training is critic-physics's.
    "critic-physics-aimed-act": (
        {**BALLISTIC, **PER_FACTOR},
        0.8,
    ),
    "critic-joint-physics-aimed-act": (
        BALLISTIC,
        0.0,
    ),
    "critic-joint-physics-aimed": (
        BALLISTIC,
        0.0,
    ),
    # Local exploration: a rounded Gaussian step of one bin on the greedy factors.
    "critic-physics-local": (
        {**BALLISTIC, **PER_FACTOR, "local_noise": 1.0},
        0.8,
    ),
    "critic-joint-physics-local": (
        {**BALLISTIC, "local_noise": 1.0},
        0.0,
    ),
    "critic-deep": (
        {**CRITIC, **PER_FACTOR, "policy_kwargs": {"head": "critic", "net_arch": [256] * 3}},
        0.8,
    ),
}
#: The landing critic: it predicts where the box lands and acts on the probability of landing
#: in the slot, from aimed starts without coordinate ascent (spec and buffer added in train())
LANDING = {
    **BALLISTIC,
    **PER_FACTOR,
    "policy_kwargs": {**BALLISTIC["policy_kwargs"], "landing": {}, "sweeps": 0},
}
VARIANTS["landing"] = (LANDING, 0.0)
VARIANTS["landing-joint"] = ({**BALLISTIC, "policy_kwargs": LANDING["policy_kwargs"]}, 0.0)
VARIANTS["landing-gs2"] = ({**LANDING, "gradient_steps": 2}, 0.0)  # two updates per toss
VARIANTS["landing-b256"] = ({**LANDING, "batch_size": 256}, 0.0)  # minibatches of 256
#: Variants whose relabelling aims this share of the relabelled rows at the slot the box
#: landed nearest (``RelabelReplayBuffer(achieved_ratio=...)``) rather than a random one
ACHIEVED = {"critic-physics-achieved": 0.5, "critic-physics-achieved-all": 1.0}
VARIANTS["critic-physics-achieved"] = VARIANTS["critic-physics"]
VARIANTS["critic-physics-achieved-all"] = VARIANTS["critic-physics"]
#: The landing critic trained on other tosses than Toss-v0's default: ``landing-empty`` (the
#: sb3-toss train default) never has a movable neighbour around the slot
#: (``TossEnv(neighbours=False)``), as it is scored; ``landing-fill`` neither, but the slots
#: further away are filled at random as the determinator's scenes are (boxes the flight and
#: the slide can meet); the others vary ``landing-empty``: histograms of the rest positions
#: (1 cm bins), epsilon at its floor after a quarter of the run, an ensemble of three
#: landing critics whose mean success the search maximises
HIST = {**LANDING, "policy_kwargs": {**LANDING["policy_kwargs"], "landing": {"bin": 0.01}}}
ENSEMBLE = {**LANDING, "policy_kwargs": {**LANDING["policy_kwargs"], "n_critics": 3}}
EMPTY = {"neighbours": False}
TRAIN_ENV = {
    "landing-empty": EMPTY,
    "landing-fill": {**EMPTY, "fill": 0.5},
    "landing-empty-hist": EMPTY,
    "landing-empty-ef25": EMPTY,
    "landing-empty-ens3": EMPTY,
    "landing-empty-ens3-t1024": EMPTY,
    "landing-empty-fits": EMPTY,
    "landing-seen": {"neighbours": True, "fill": 0.5, "observe_neighbours": True},
}
VARIANTS["landing-empty"] = VARIANTS["landing"]
VARIANTS["landing-fill"] = VARIANTS["landing"]
VARIANTS["landing-hist"] = (HIST, 0.0)  # among the 12 C-patterns
VARIANTS["landing-empty-hist"] = (HIST, 0.0)
VARIANTS["landing-empty-ef25"] = ({**LANDING, "exploration_fraction": 0.25}, 0.0)
VARIANTS["landing-empty-ens3"] = (ENSEMBLE, 0.0)
#: ``-t1024``: the ensemble with sb3-toss train's 1024 starts in the searches made while
#: training (acting keeps 2048)
VARIANTS["landing-empty-ens3-t1024"] = (
    {
        **ENSEMBLE,
        "policy_kwargs": {**ENSEMBLE["policy_kwargs"], "candidates": 1024, "act_candidates": 2048},
    },
    0.0,
)
#: ``-fits``: the landing critic learns ``info["fits"]`` (in the slot and clear of a box in
#: every slot beside it) in place of ``info["in_slot"]``
VARIANTS["landing-empty-fits"] = VARIANTS["landing"]
#: ``-seen``: trained among the 12 C-patterns with the further slots half filled, as the
#: determinator's scenes are, observing the eight cells around the target
VARIANTS["landing-seen"] = VARIANTS["landing"]


class ScoreAt(BaseCallback):
    """Scores the greedy policy at given timesteps of one run (a learning curve)."""

    def __init__(self, at: list[int], args: argparse.Namespace, seed: int) -> None:
        super().__init__()
        self.at, self.args, self.seed = sorted(at), args, seed
        self.curve: list[tuple[int, float, list]] = []

    def _on_step(self) -> bool:
        if self.at and self.num_timesteps >= self.at[0]:
            self.at.pop(0)
            self.curve.append((self.num_timesteps, *score(self.model, self.args, self.seed)))
        return True


def train(
    variant: str, args: argparse.Namespace, seed: int, callback: BaseCallback | None = None
) -> BranchingDQN:
    kwargs, relabel = VARIANTS[variant]
    env_kwargs = {"object_name": args.object}
    if args.setting == "paper":
        env_kwargs.update(paper_state=True, cpattern="C1F1M0")
        relabel = 0.0  # no target to aim elsewhere
    else:
        env_kwargs.update(TRAIN_ENV.get(variant, {}))
    env = gym.make("sb3_toss/Toss-v0", **env_kwargs)
    extra = {}
    if relabel > 0:
        extra = {
            "replay_buffer_class": RelabelReplayBuffer,
            "replay_buffer_kwargs": {
                "relabeller": env.unwrapped.relabeller(),
                "relabel_ratio": relabel,
                "free_only": variant == "critic-free-relabel",
                "achieved_ratio": ACHIEVED.get(variant, 0.0),
            },
        }
    if variant.startswith("landing"):
        extra = {"replay_buffer_class": LandingReplayBuffer}
        if variant.endswith("-fits"):
            extra["replay_buffer_kwargs"] = {"label": "fits"}
    if "-aimed" in variant or variant.startswith("landing"):
        spec = aimed_starts_spec(env.unwrapped.obj, paper_state=args.setting == "paper")
        policy_kwargs = {
            **kwargs["policy_kwargs"],
            "search_starts": spec,
            "starts_in_training": not variant.endswith("-act"),  # landing: aimed in training
        }
        kwargs = {**kwargs, "policy_kwargs": policy_kwargs}
    model = BranchingDQN("MlpPolicy", env, seed=seed, device="cpu", **kwargs, **extra)
    model.learn(args.steps, callback=callback)
    env.close()
    return model


def score(model: BranchingDQN, args: argparse.Namespace, seed: int) -> tuple[float, list]:
    """In-slot share of greedy tosses (and per grid row for the target setting)."""
    if args.setting == "paper":
        env = gym.make(
            "sb3_toss/Toss-v0", object_name=args.object, paper_state=True, cpattern="C1F1M0"
        )
        hits = 0
        obs, _ = env.reset(seed=1000 + seed)
        for _ in range(args.eval):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, _, truncated, info = env.step(action)
            hits += bool(info["in_slot"])
            if truncated:
                obs, _ = env.reset()
        env.close()
        return hits / args.eval, []
    table = slot_accuracy(model, {"object_name": args.object}, args.per_slot, 1000 + seed)
    rows = (table.groupby("row")["in_slot"].sum() / (5 * args.per_slot)).to_numpy()
    return float(rows.mean()), rows.round(3).tolist()


def pt_table(model: BranchingDQN, args: argparse.Namespace, seed: int) -> dict:
    """PT success per C-pattern in the task determinator's scenes (``sb3-toss pt-table``'s:
    the other slots filled at random), its mean over the three with no movable neighbour
    and over all 12, and its rank correlation with the paper's Table I."""
    from sb3_toss.commands.pt_table import PT_TABLE_SEED
    from sb3_toss.envs.arrangement import Simulator, Tosser, evaluation_set
    from sb3_toss.objects import get_object
    from sb3_toss.patterns import ALL_CPATTERNS, paper_table, spearman

    obj = get_object(args.object)
    sim = Simulator(obj, Tosser({obj.name: model}), "hand")
    rates = {}
    for pattern in ALL_CPATTERNS:
        envs = evaluation_set(
            obj, per_pattern=args.pt_trials, seed=PT_TABLE_SEED + seed, patterns=[pattern]
        )
        rates[pattern.name] = sum(sim(env, "PT", 0).success for env in envs) / len(envs)
    sim.close()
    paper = {p.name: v for p, v in paper_table().items() if v is not None}
    rho = spearman([rates[n] for n in paper], list(paper.values()))
    open_mean = sum(rates[n] for n in ("C1F1M0", "C2F2M0", "C3F3M0")) / 3
    mean = sum(rates.values()) / len(rates)
    return {"pt": {k: round(v, 3) for k, v in rates.items()}, "pt_m0": round(open_mean, 3)} | {
        "pt_mean": round(mean, 3),
        "spearman": round(rho, 3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    parser.add_argument("--setting", choices=("paper", "target"), default="target")
    parser.add_argument("--steps", type=int, default=20000, help="training tosses")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--variants", nargs="+", default=["critic"], choices=list(VARIANTS))
    parser.add_argument("--object", default="O1")
    parser.add_argument("--eval", type=int, default=200, help="greedy tosses (paper)")
    parser.add_argument("--per-slot", type=int, default=10, help="greedy tosses per slot")
    parser.add_argument(
        "--score-at", type=int, nargs="*", default=[], help="also score at these timesteps"
    )
    parser.add_argument(
        "--pt-trials",
        type=int,
        default=0,
        help="also PT tosses per C-pattern in the determinator's scenes (target setting)",
    )
    parser.add_argument(
        "--models",
        nargs="+",
        default=None,
        help="score these saved models (target setting) instead of training, with --seeds",
    )
    parser.add_argument(
        "--save-dir", default=None, help="keep every trained model as <dir>/<variant>-s<seed>.zip"
    )
    args = parser.parse_args()
    if min(args.steps, args.eval, args.per_slot) < 1 or args.pt_trials < 0:
        parser.error("--steps, --eval and --per-slot must be at least 1, --pt-trials >= 0")
    th.set_num_threads(1)  # small networks; and two of these may share a machine's cores
    if args.models:
        # Saved models scored as trained ones are, each with the seed beside it.
        if len(args.models) != len(args.seeds):
            parser.error(f"--models: {len(args.models)} models need as many --seeds")
        from sb3_toss.models import load_toss_model

        for path, seed in zip(args.models, args.seeds, strict=True):
            try:
                model = load_toss_model(path)
            except UsageError as exc:
                parser.error(str(exc))
            rate, rows = score(model, args, seed)
            extra = pt_table(model, args, seed) if args.pt_trials else {}
            record = {"model": path, "seed": seed, "in_slot": round(rate, 3), "rows": rows}
            print(json.dumps(record | extra), flush=True)
        return
    for variant in args.variants:
        for seed in args.seeds:
            t0 = time.perf_counter()
            curve = ScoreAt([t for t in args.score_at if t < args.steps], args, seed)
            model = train(variant, args, seed, curve)
            elapsed = time.perf_counter() - t0  # includes the intermediate scoring
            if args.save_dir:
                model.save(f"{args.save_dir}/{variant}-s{seed}.zip")
            rate, rows = score(model, args, seed)
            extra = (
                pt_table(model, args, seed) if args.pt_trials and args.setting == "target" else {}
            )
            for steps, at_rate, at_rows in curve.curve:
                print(
                    json.dumps(
                        {"variant": variant, "seed": seed, "steps": steps, "in_slot": at_rate}
                        | {"rows": at_rows, "partial": True}
                    ),
                    flush=True,
                )
            print(
                json.dumps(
                    {
                        "variant": variant,
                        "setting": args.setting,
                        "seed": seed,
                        "steps": args.steps,
                        "in_slot": round(rate, 3),
                        "rows": rows,
                        "train_s": round(elapsed),
                    }
                    | extra
                ),
                flush=True,
            )


if __name__ == "__main__":
    main()
