"""The Tossing Motion Generator's training protocol: prior-knowledge stage, main stage, then
(for the landing critic) the crowd stage that teaches its ranker the slots among boxes.

``sb3-toss train`` and the Optuna objective both build a :class:`TrainConfig` and call
:func:`train`. A run folder holds::

    config.json        the configuration (``sb3-toss train --config`` reads it back)
    prior.zip          the model after the prior-knowledge stage
    model.zip          the final model (the main stage's until the crowd stage ends)
    rewards.csv        one row per toss: reward, measurements, grasp, C-pattern
    reward_curve.png   total reward per episode and its moving mean (paper Fig. 5a)
    tb/                TensorBoard logs
    checkpoint/        model + replay buffer + progress, written on a schedule and on
                       Ctrl-C or a crash; ``--resume`` continues from it
"""

from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from sb3_toss.errors import UsageError
from sb3_toss.objects import custom_object, get_object
from sb3_toss.reward import RewardConfig

STAGES = ("prior", "main", "crowd")
# The file a stage's first weights come from when a run resumes at its start.
PREVIOUS = {"main": "prior.zip", "crowd": "model.zip"}
#: What a run writes into its folder (``--overwrite`` removes these and nothing else)
RUN_FILES = (
    "config.json", "prior.zip", "model.zip", "rewards.csv", "reward_curve.png", "tb",
    "checkpoint", "eval", "playbook.csv", "open_book.csv", "timings.csv",
)  # fmt: skip
#: ``timings.csv``'s columns: one row per part of a run as it ends (a stage, or a book after
#: its stage), its wall seconds and its tosses (a resumed part counts from its resume)
TIMING_COLUMNS = ("part", "seconds", "tosses")


#: The paper's learner (branching heads, gamma 0.8, no relabelling, eq. 1's exploration with
#: epsilon falling over the whole run): ``sb3-toss train --paper-learner``, or these
#: settings in a config file
PAPER_LEARNER: dict[str, Any] = {
    "head": "branching",
    "gamma": 0.8,
    "relabel_ratio": 0.0,
    "branch_exploration": "joint",
    "exploration_fraction": 1.0,
    "action_features": None,
    "aimed_search": False,
    "aimed_training": False,
}


DEFAULT_RELABEL_RATIO = 0.8
#: ``crowd_pick``'s values: the network's ``crowd={"pick": ...}`` (``sb3_toss.bdqn.policies.
#: CROWD_PICKS``, the same, checked by the tests; kept here so that a config needs no torch)
CROWD_PICKS = ("ranker", "touch")
#: The crowd stage's length as a share of the main stage's episodes (``crowd_episodes=None``)
CROWD_SHARE = 0.2
#: Share of the slots beyond the target's four sides that hold a box in the crowd stage, as
#: in the task determinator's scenes
CROWD_FILL = 0.5
#: ``TrainConfig.time_budget``'s default: 15 minutes of wall time per run
TIME_BUDGET = 900.0
#: The crowd playbook's wall time per toss as a share of the crowd stage's per toss before
#: it, an upper bound (the time budget's estimate, :func:`playbook_seconds`): against the
#: most tosses the playbook could make (:func:`~sb3_toss.envs.playbook.most_tosses`) it took
#: 0.37-0.64 of the stage's time per toss in 13 runs of the three objects, with full and
#: shortened crowd stages, on fast and slow days (``benchmarks/playbook_time.py``)
PLAYBOOK_TOSS_SHARE = 0.65
#: Seconds the time budget keeps for what follows the crowd stage whatever its length: the
#: playbook's worker processes starting and loading the model, the last saves, the reward
#: curve's plot
END_RESERVE = 15.0
#: ``TrainConfig.head``: the policy's heads, and ``"landing"``: the critic that learns where
#: the box lands (``policy_kwargs={"head": "critic", "landing": {...}}``)
TRAIN_HEADS = ("branching", "sequential", "critic", "landing")

#: TrainConfig fields that are BranchingDQN arguments of the same name, passed through as
#: they are (``TrainConfig.algo_kwargs``); their defaults are checked against BranchingDQN's
#: own (the paper's) in the tests, so the two cannot drift apart
ALGO_FIELDS = (
    "learning_rate", "gamma", "batch_size", "buffer_size", "learning_starts",
    "target_update_interval", "exploration_initial_eps", "exploration_final_eps",
    "exploration_fraction", "td_target", "branch_exploration", "local_noise",
)  # fmt: skip

# Settings by the JSON type they take (checked strictly: a bool is not a number, 1e3 is not
# an integer, "yes" is not a bool), so a hand-edited config fails up front with its name.
_INTS = (
    "episodes", "episode_length", "n_envs", "seed", "batch_size", "buffer_size",
    "learning_starts", "target_update_interval", "gradient_steps", "checkpoint_every",
    "search_candidates", "crowd_k",
)  # fmt: skip
_FLOATS = (
    "learning_rate", "gamma", "exploration_initial_eps", "exploration_final_eps",
    "exploration_fraction", "local_noise", "fill",
)  # fmt: skip
_STRS = ("object_name", "arm", "head", "td_target", "branch_exploration", "crowd_pick")
_BOOLS = (
    "paper_state",
    "neighbours",
    "observe_neighbours",
    "dueling",
    "aimed_search",
    "aimed_training",
    "crowd_value",
    "crowd_touch",
    "playbook_lobs",
    "playbook_diagonal",
    "playbook_model",
    "playbook_ranked",
    "playbook_open",
    "train_while_stepping",
)
# Replay memory per stored toss (observations twice, action, reward, flags, landing) with
# room to spare; a buffer that would take more than half the machine's memory is refused.
_BYTES_PER_TRANSITION = 256
MAX_BATCH_SIZE = 65_536


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def _check_types(config: TrainConfig) -> None:
    def bad(name: str, what: str) -> UsageError:
        return UsageError(f"{name}={getattr(config, name)!r} must be {what}")

    for name in _INTS:
        if not _is_int(getattr(config, name)):
            raise bad(name, "an integer")
    for name in ("prior_episodes", "n_critics", "crowd_episodes", "training_candidates"):
        if getattr(config, name) is not None and not _is_int(getattr(config, name)):
            raise bad(name, "an integer or null")
    for name in _FLOATS:
        value = getattr(config, name)
        if not _is_number(value) or not math.isfinite(value):
            raise bad(name, "a finite number")
    for name in _STRS:
        if not isinstance(getattr(config, name), str):
            raise bad(name, "a string")
    if config.action_features is not None and not isinstance(config.action_features, str):
        raise bad("action_features", "a name of action features or null")
    if config.crowd_playbook is not None and not isinstance(config.crowd_playbook, bool):
        raise bad("crowd_playbook", "true, false or null")
    budget = config.time_budget
    if budget is not None and (not _is_number(budget) or not math.isfinite(budget) or budget <= 0):
        raise bad("time_budget", "a positive number of seconds or null")
    rounds = config.playbook_rounds
    if rounds is not None:
        from sb3_toss.envs.playbook import check_rounds

        ok = isinstance(rounds, (list, tuple)) and all(
            isinstance(r, (list, tuple)) and len(r) == 2 and all(map(_is_int, r)) for r in rounds
        )
        try:
            if ok:
                check_rounds(rounds)  # the playbook's own rule for its halving
        except UsageError:
            ok = False
        if not ok:
            raise bad(
                "playbook_rounds",
                "null or [[scenes, kept], ...] of positive sizes ending in 1 kept",
            )
    if config.cpattern is not None and not isinstance(config.cpattern, str):
        raise bad("cpattern", "a C-pattern label or null")
    for name in _BOOLS:
        if not isinstance(getattr(config, name), bool):
            raise bad(name, "true or false")
    arch = config.net_arch
    if not isinstance(arch, (list, tuple)) or not all(_is_int(v) and v > 0 for v in arch):
        raise bad("net_arch", "a list of positive layer sizes")
    size = config.size_mm
    if size is not None and (
        not isinstance(size, (list, tuple)) or len(size) != 3 or not all(map(_is_number, size))
    ):
        raise bad("size_mm", "null or [width, depth, height] in mm")
    if not isinstance(config.reward, (dict, RewardConfig)):
        raise bad("reward", "an object of reward parameters")


def _physical_memory() -> int | None:
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):  # not a POSIX system: no check
        return None


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (defaults: the paper's protocol, with the
    learner that measures best: the landing critic, which learns where each toss puts the box
    with the swing's ballistic landing as a further input and tosses where the box most
    likely lands upright in its slot, searched from aimed starts, with per-factor
    exploration over the first half of each stage; see ``PAPER_LEARNER`` for the paper's).

    :param object_name: trained object (``O1``-``O3``, or any catalogue name)
    :param size_mm: custom box (width, depth, height) in mm instead of ``object_name``
    :param episodes: main-stage episodes (paper: 1000)
    :param prior_episodes: prior-knowledge episodes (the paper gives no number; default
        one tenth of ``episodes``, at least 1; 0 skips the stage)
    :param episode_length: tosses per episode (paper: 30)
    :param n_envs: simulators in parallel (subprocesses when > 1)
    :param seed: seed of the envs, the sampler and the network
    :param paper_state: the paper's exact 4-value observation with one fixed target
    :param cpattern: train in this C-pattern only (a label such as ``"C1F1M0"``); ``None``:
        see ``neighbours``
    :param neighbours: main-stage tosses among movable neighbours too: a C-pattern drawn
        uniformly from the 12 for every episode. Default ``False``: no movable neighbour, the
        slot drawn uniformly from the 20 (C1F1M0, C2F2M0 or C3F3M0 by its walls): the
        tosser cannot see its neighbours, and learns the toss far better without them
        (``benchmarks/online_learners.py``, ``landing-empty``). The prior-knowledge stage,
        whose reward is for avoiding the objects around the slot, always has them
    :param fill: probability that each slot beyond the target's four sides holds a box in
        both stages (``TossEnv(fill=...)``; default 0: none). The task determinator's scenes
        fill half of them; training among them (0.5) tosses better there and worse in an
        empty container (``landing-fill``)
    :param observe_neighbours: the tosser observes the eight cells around its target
        (``TossEnv(observe_neighbours=True)``, 14 values); target-conditioned only
    :param arm: the toss's robot: ``"hand"`` (the fast toss) or ``"full"`` (the full arm)
    :param reward: main-stage reward (paper eqs. 2-5); the prior stage uses its thresholds
        with ``mode="prior"``
    :param learning_rate: paper: 0.001
    :param gamma: paper: 0.8; default 0: a toss does not change the next grasp or target,
        so the discounted future adds the same to every action and only costs a search
    :param batch_size: paper: 64
    :param net_arch: paper: two hidden layers of 256
    :param exploration_initial_eps: paper: 0.95
    :param exploration_final_eps: paper: 0.05
    :param exploration_fraction: share of each stage over which epsilon falls (the paper's
        "0.95 decreasing to 0.05" read as over the whole run: 1.0; default 0.5)
    :param buffer_size: replay buffer size
    :param learning_starts: tosses before the first gradient step
    :param target_update_interval: tosses between target-network updates
    :param dueling: dueling aggregation of the branch heads
    :param head: Q-heads: ``"landing"`` (default: the critic that learns where the box lands
        and acts on the probability of landing it in the slot, see :mod:`~sb3_toss.envs.landing`),
        ``"branching"`` (the paper's), ``"sequential"`` or ``"critic"`` (the reward's)
        (see :class:`~sb3_toss.bdqn.policies.BranchingQNetwork`)
    :param relabel_ratio: share of every main-stage minibatch aimed at another slot in
        hindsight (:class:`~sb3_toss.envs.relabel.RelabelReplayBuffer`); target-conditioned
        observation only; ``None`` (default): 0.8, or 0 with ``paper_state`` or
        ``observe_neighbours``; 0 turns it off
    :param td_target: ``"mean"`` (BDQ) or ``"independent"``
    :param branch_exploration: ``"joint"`` (paper eq. 1) or ``"independent"`` (default:
        every factor random with probability epsilon on its own)
    :param local_noise: exploration near the greedy action: the standard deviation in bins of
        a rounded Gaussian step on every factor epsilon leaves greedy (0: none)
    :param action_features: features of the action the critic takes besides its bins
        (``"toss-ballistic"``: the swing's ballistic landing, see
        :mod:`~sb3_toss.envs.ballistic`, the default); ``None``: the bins alone. The critic
        head only; the other heads ignore it
    :param aimed_search: when acting deterministically (evaluation, the arrangement, every
        command that uses the model), the critic's search starts from actions whose
        ballistic landing is at the target and whose tool arrives upright
        (:class:`~sb3_toss.envs.ballistic.AimedStarts`) instead of fixed random ones
        (default). The critic head only; the other heads ignore it
    :param aimed_training: the same aimed starts for training's search too (exploration's
        greedy factors and the greedy action); needs ``aimed_search``
    :param search_candidates: starts of the critic's search when acting (``candidates``
        of :class:`~sb3_toss.bdqn.policies.BranchingQNetwork`, or ``act_candidates`` where
        ``training_candidates`` differs), and of the crowd stage's proposals
    :param training_candidates: starts of the searches made while training (the greedy
        action of the prior and main stages); ``None`` (default): 1024 for the landing
        critic (at about half the search's cost its greedy tosses land about 2 points less
        often than with 2,048 starts, ``benchmarks/search_size.py``; acting is unchanged),
        ``search_candidates`` for any other head
    :param n_critics: critics with their own torsos (critic heads only): the reward critic's
        search maximises their minimum; the landing critic's are an ensemble whose mean
        probability of success it maximises. ``None`` (default): three landing critics (a
        few points more in slot than one, at 1.65x the training time,
        ``landing-empty-ens3``), one critic of any other head
    :param crowd_episodes: episodes of the crowd stage, after the main stage: tosses into the
        12 C-patterns with half the further slots filled, each drawn uniformly from the
        landing critic's ``crowd_k`` best, teach a crowd ranker which of them lands among
        the boxes the observation shows (the observation then codes the eight cells around
        the target, which the critic itself does not read; see
        :class:`~sb3_toss.bdqn.policies.BranchingQNetwork`'s ``crowd``). ``None`` (default):
        ``CROWD_SHARE`` of ``episodes`` for the landing critic on the target-conditioned state,
        else 0; 0 skips the stage
    :param crowd_k: the critic's best actions the crowd ranker chooses among
    :param crowd_value: the crowd ranker also takes the critic's own value of each action (the
        logit of its probability of success) as an input (default: 2.6 points more in slot
        offline for O1 and for O2, ``benchmarks/crowd_offline.py --variants cells value``)
    :param crowd_touch: the crowd ranker also takes a touch head's opinion of which of the
        eight cells around the slot each action's box would reach into, learned during the
        main stage from every toss in the open container (``Toss-v0(cell_hits=True)``;
        ``crowd={"touch": True}``)
    :param crowd_pick: how the model chooses among the critic's ``crowd_k`` best where a box
        stands around the slot: ``"ranker"`` (the crowd ranker) or ``"touch"`` (the critic's
        probability of landing times the touch head's of meeting no box; needs
        ``crowd_touch``, and no crowd stage: ``crowd_episodes`` defaults to 0)
    :param crowd_playbook: after the crowd stage has trained the ranker, build a playbook:
        for every slot and number of boxes beside it, the one toss among the model's own
        that landed most often among such boxes (``sb3_toss.envs.playbook``, about 12,600
        more tosses after a crowd stage of 6,000 or more, proportionally fewer after a
        shorter one). The model then tosses the playbook's action wherever a box stands
        beside the slot. ``None`` (default): built whenever a crowd stage trains the ranker
    :param playbook_rounds: the playbook's successive halving, ``[[scenes, kept], ...]``
        ending in one kept, and the open container's (``playbook_open``) (``None``:
        ``sb3_toss.envs.playbook.ROUNDS`` among boxes, ``OPEN_ROUNDS`` in the open container;
        ``LONG_ROUNDS``, ``[[4, 8], [8, 3], [48, 1]]``, chooses better among boxes at about
        6,000 more tosses, which do not fit 15 minutes on two cores)
    :param playbook_lobs: the playbook's candidates hold, besides the model's own, as many
        steep lobs onto the slot (``sb3_toss.envs.ballistic.steep_lobs``): between boxes a box
        that drops steeply slides less into them (Table I's mean +5 to +12 points on three
        models, ``benchmarks/crowd_playbook.py --lobs 32``)
    :param playbook_diagonal: the playbook also keeps a toss for each slot whose only
        neighbouring boxes stand in its diagonal cells (none beside it: the C-patterns of
        walls alone among the determinator's boxes), which the ranker chose for before
    :param playbook_model: the model's own choice, for each grasp, competes in every halving
        of the playbook; where it is kept the entry stays empty and the model chooses there
    :param playbook_ranked: the playbook's candidates are the model's own tosses with its crowd
        ranker choosing among the critic's best (default); ``False``: the critic's own
        choices, the ranker set aside while they are drawn (the model's own choice still
        competes as the model acts). Measured, not kept: rebuilt so, the playbooks of the
        report's six models landed no more often among boxes
        (``benchmarks/crowd_playbook.py --variants diagonal-model-critic``)
    :param playbook_open: with a playbook, after the main stage also keep a toss for each
        slot of the open container (no box in any of the eight cells around it): the one
        among the model's own tosses there, and the model itself, that landed most often by
        successive halving (``sb3_toss.envs.playbook.build_open_book``, 6,800 tosses). Where
        the model itself was kept, it goes on choosing for each grasp
    :param gradient_steps: gradient steps per toss
    :param train_while_stepping: with ``n_envs > 1``, a step's gradient steps run while the
        simulators compute the next step (BranchingDQN's ``train_while_stepping``: the same
        updates one step later; a 100-episode run with two simulators took 0.87x the time)
    :param checkpoint_every: tosses between checkpoints (0: only on interruption)
    :param time_budget: wall time (s) the run should take, counted from the start of
        :func:`train`: the crowd stage ends early, and its playbook is built proportionally
        smaller, where the stage's own pace says the stage and its playbook would end the
        run after it (:func:`crowd_must_stop`). The prior and main stages always run in
        full. ``None``: no budget (the run is then the same on any machine for its seed)
    """

    object_name: str = "O1"
    size_mm: tuple[float, float, float] | None = None
    episodes: int = 1000
    prior_episodes: int | None = None
    episode_length: int = 30
    n_envs: int = 1
    seed: int = 0
    paper_state: bool = False
    cpattern: str | None = None
    neighbours: bool = False
    fill: float = 0.0
    observe_neighbours: bool = False
    arm: str = "hand"
    reward: RewardConfig = field(default_factory=RewardConfig)
    learning_rate: float = 1e-3
    gamma: float = 0.0
    batch_size: int = 64
    net_arch: tuple[int, ...] = (256, 256)
    exploration_initial_eps: float = 0.95
    exploration_final_eps: float = 0.05
    exploration_fraction: float = 0.5
    buffer_size: int = 100_000
    learning_starts: int = 100
    target_update_interval: int = 500
    dueling: bool = False
    head: str = "landing"
    relabel_ratio: float | None = None
    td_target: str = "mean"
    branch_exploration: str = "independent"
    local_noise: float = 0.0
    action_features: str | None = "toss-ballistic"
    aimed_search: bool = True
    aimed_training: bool = False
    search_candidates: int = 2048
    training_candidates: int | None = None
    n_critics: int | None = None
    crowd_episodes: int | None = None
    crowd_k: int = 32
    crowd_value: bool = True
    crowd_touch: bool = False
    crowd_pick: str = "ranker"
    crowd_playbook: bool | None = None
    playbook_rounds: tuple[tuple[int, int], ...] | None = None
    playbook_lobs: bool = True
    playbook_diagonal: bool = True
    playbook_model: bool = True
    playbook_ranked: bool = True
    playbook_open: bool = True
    gradient_steps: int = 1
    train_while_stepping: bool = True
    checkpoint_every: int = 3000
    time_budget: float | None = TIME_BUDGET

    def __post_init__(self) -> None:
        _check_types(self)
        if self.size_mm is not None:
            object.__setattr__(self, "size_mm", tuple(float(v) for v in self.size_mm))
            custom_object(*self.size_mm)
        else:
            get_object(self.object_name)
        object.__setattr__(self, "net_arch", tuple(int(v) for v in self.net_arch))
        if self.playbook_rounds is not None:
            rounds = tuple((int(n), int(keep)) for n, keep in self.playbook_rounds)
            object.__setattr__(self, "playbook_rounds", rounds)
        if self.cpattern is not None:
            from sb3_toss.patterns import parse_cpattern

            pattern = parse_cpattern(self.cpattern)
            if self.paper_state and pattern.n_walls:
                # The paper state's one slot is inside the grid: no walls around it.
                raise UsageError(
                    f"cpattern={self.cpattern!r} has walls; the paper state's slot has none"
                )
        if self.arm not in ("hand", "full"):  # the settings of World(arm=...)
            raise UsageError(f"arm={self.arm!r}: expected 'hand' or 'full'")
        if self.head not in TRAIN_HEADS:
            raise UsageError(
                f"head={self.head!r}: expected one of {', '.join(map(repr, TRAIN_HEADS))}"
            )
        if self.head == "landing" and not self.aimed_search:
            raise UsageError("head='landing' needs aimed_search=True (its search reads the target)")
        if self.head != "branching" and self.dueling:
            raise UsageError("dueling=True needs head='branching'")
        if self.action_features is not None:
            from sb3_toss.bdqn.policies import ACTION_FEATURES

            if self.action_features not in ACTION_FEATURES:
                raise UsageError(
                    f"action_features={self.action_features!r}: expected one of "
                    f"{', '.join(map(repr, ACTION_FEATURES))} or null"
                )
        if self.aimed_training and not self.aimed_search:
            raise UsageError("aimed_training=True needs aimed_search=True")
        if self.local_noise < 0.0:
            raise UsageError(f"local_noise={self.local_noise} must be at least 0")
        ratio = self.relabel_ratio
        if ratio is not None and (
            isinstance(ratio, bool)
            or not isinstance(ratio, (int, float))
            or not 0.0 <= ratio <= 1.0
        ):
            raise UsageError(f"relabel_ratio={ratio!r} must be in [0, 1]")
        if ratio and self.paper_state:
            raise UsageError(
                f"relabel_ratio={self.relabel_ratio} needs the target in the observation: "
                "paper_state=False"
            )
        if ratio and self.observe_neighbours:
            # A relabelled toss would be aimed at a slot whose neighbourhood it never saw.
            raise UsageError(
                f"relabel_ratio={self.relabel_ratio} cannot aim tosses at other slots when the "
                "observation holds the target's neighbourhood: observe_neighbours=False"
            )
        if self.head == "landing" and self.relabel_ratio:
            raise UsageError(
                f"relabel_ratio={self.relabel_ratio} does not apply to head='landing': it learns "
                "landings, which are the same whatever slot was aimed at"
            )
        if isinstance(self.reward, dict):
            object.__setattr__(self, "reward", RewardConfig.from_dict(self.reward))
        for name in (
            "episodes",
            "episode_length",
            "n_envs",
            "batch_size",
            "buffer_size",
            "gradient_steps",
            "search_candidates",
            "training_candidates",
            "n_critics",
        ):
            value = getattr(self, name)
            if name in ("n_critics", "training_candidates") and value is None:
                continue  # the head's default
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise UsageError(f"{name}={value!r} must be a positive integer")
        for name in ("prior_episodes", "crowd_episodes"):
            value = getattr(self, name)
            if value is not None and value < 0:
                raise UsageError(f"{name}={value!r} must be 0 or more")
        if self.crowd_k < 1:
            raise UsageError(f"crowd_k={self.crowd_k} must be a positive integer")
        if self.crowd_pick not in CROWD_PICKS:
            raise UsageError(f"crowd_pick={self.crowd_pick!r}: expected one of {CROWD_PICKS}")
        if self.crowd_pick == "touch" and not self.crowd_touch:
            raise UsageError("crowd_pick='touch' needs the touch head: crowd_touch=true")
        if self.crowd_playbook is True and (
            self.n_crowd_episodes == 0 or self.crowd_pick != "ranker"
        ):
            raise UsageError(
                "crowd_playbook=true is built by the crowd stage: it needs crowd_episodes > 0 "
                "(or its default) and crowd_pick='ranker'"
            )
        if self.playbook_rounds is not None and not self.playbook:
            raise UsageError(
                "playbook_rounds sets the crowd playbook's halving: the run builds no playbook "
                "(it needs a crowd stage that trains the ranker, and crowd_playbook not false)"
            )
        if self.crowd_episodes or self.crowd_pick == "touch":
            what = "crowd_pick='touch'" if self.crowd_pick == "touch" else "crowd_episodes"
            if what == "crowd_episodes":
                what = f"crowd_episodes={self.crowd_episodes}"
            needs = (
                ("head='landing'", self.head == "landing"),
                ("paper_state=False", not self.paper_state),
                (
                    "observe_neighbours=False (the crowd ranker sees them, the critic not)",
                    not self.observe_neighbours,
                ),
            )
            for need, met in needs:
                if not met:
                    raise UsageError(f"{what} needs {need}")
        memory = _physical_memory()
        if memory and self.buffer_size * _BYTES_PER_TRANSITION > memory // 2:
            raise UsageError(
                f"buffer_size={self.buffer_size} needs about "
                f"{self.buffer_size * _BYTES_PER_TRANSITION / 2**30:.0f} GiB, more than half "
                f"of this machine's {memory / 2**30:.0f} GiB"
            )
        if self.batch_size > min(self.buffer_size, MAX_BATCH_SIZE):
            raise UsageError(
                f"batch_size={self.batch_size} must be at most buffer_size={self.buffer_size} "
                f"and {MAX_BATCH_SIZE}"
            )
        # A seed is NumPy's and Gymnasium's: 0 to 2**32 - 1.
        if not 0 <= self.seed < 2**32:
            raise UsageError(f"seed={self.seed!r} must be 0 to 2**32 - 1")
        for name in ("learning_starts", "target_update_interval", "checkpoint_every"):
            if getattr(self, name) < 0:
                raise UsageError(f"{name}={getattr(self, name)!r} must be 0 or more")
        if not 0.0 < self.learning_rate < 1.0:
            raise UsageError(f"learning_rate={self.learning_rate} must be in (0, 1)")
        if not 0.0 <= self.gamma <= 1.0:
            raise UsageError(f"gamma={self.gamma} must be in [0, 1]")
        if not 0.0 <= self.fill <= 1.0:
            raise UsageError(f"fill={self.fill} must be a probability in [0, 1]")
        if self.observe_neighbours and self.paper_state:
            raise UsageError("observe_neighbours=True needs the target: paper_state=False")
        if not 0.0 < self.exploration_fraction <= 1.0:
            raise UsageError(f"exploration_fraction={self.exploration_fraction} must be in (0, 1]")
        if not 0.0 <= self.exploration_final_eps <= self.exploration_initial_eps <= 1.0:
            raise UsageError(
                f"exploration_final_eps={self.exploration_final_eps} and "
                f"exploration_initial_eps={self.exploration_initial_eps} must satisfy "
                "0 <= final <= initial <= 1"
            )

    @property
    def critics(self) -> int:
        """``n_critics``, or the head's default: an ensemble of three landing critics, one
        critic of any other head."""
        if self.n_critics is not None:
            return self.n_critics
        return 3 if self.head == "landing" else 1

    @property
    def train_candidates(self) -> int:
        """``training_candidates``, or the head's default: 1024 starts for the landing critic,
        ``search_candidates`` for any other head."""
        if self.training_candidates is not None:
            return self.training_candidates
        return (
            min(1024, self.search_candidates) if self.head == "landing" else self.search_candidates
        )

    def algo_kwargs(self) -> dict[str, Any]:
        """The BranchingDQN keyword arguments this config sets (:data:`ALGO_FIELDS`)."""
        return {name: getattr(self, name) for name in ALGO_FIELDS}

    @property
    def relabel(self) -> float:
        """The share of main-stage minibatches relabelled (``relabel_ratio`` resolved)."""
        if self.relabel_ratio is not None:
            return float(self.relabel_ratio)
        if self.paper_state or self.observe_neighbours or self.head == "landing":
            return 0.0
        return DEFAULT_RELABEL_RATIO

    @property
    def n_prior_episodes(self) -> int:
        if self.prior_episodes is not None:
            return self.prior_episodes
        return max(1, self.episodes // 10)

    @property
    def n_crowd_episodes(self) -> int:
        """``crowd_episodes``, or its default: ``CROWD_SHARE`` of the main stage's (at least
        1) for the landing critic on the target-conditioned state, else none."""
        if self.crowd_episodes is not None:
            return self.crowd_episodes
        if self.head != "landing" or self.paper_state or self.observe_neighbours:
            return 0
        if self.crowd_pick == "touch":  # the ranker would never be asked
            return 0
        return max(1, round(CROWD_SHARE * self.episodes))

    @property
    def playbook(self) -> bool:
        """Whether the run builds a crowd playbook (``crowd_playbook`` resolved: by default
        whenever a crowd stage trains the ranker)."""
        if self.crowd_playbook is not None:
            return self.crowd_playbook
        return self.n_crowd_episodes > 0 and self.crowd_pick == "ranker"

    @property
    def crowd(self) -> bool:
        """Whether the model chooses among the critic's best where a box is around the slot
        (a crowd stage, or ``crowd_pick="touch"``): it then observes the eight cells."""
        return self.n_crowd_episodes > 0 or self.crowd_pick == "touch"

    def stage_timesteps(self, stage: str) -> int:
        episodes = {
            "prior": self.n_prior_episodes,
            "main": self.episodes,
            "crowd": self.n_crowd_episodes,
        }[stage]
        return episodes * self.episode_length

    @property
    def label(self) -> str:
        if self.size_mm is not None:
            return "box-" + "x".join(f"{v:g}" for v in self.size_mm)
        return self.object_name

    def to_dict(self) -> dict[str, Any]:
        data = asdict(self)
        data["reward"] = self.reward.to_dict()
        data["net_arch"] = list(self.net_arch)
        data["size_mm"] = list(self.size_mm) if self.size_mm is not None else None
        if self.playbook_rounds is not None:
            data["playbook_rounds"] = [list(r) for r in self.playbook_rounds]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise UsageError(f"unknown training setting(s): {', '.join(unknown)}")
        return cls(**data)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> TrainConfig:
        """Read a config file (JSON); a missing or unreadable file is a ``ValueError``."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError:
            raise UsageError(f"config file '{path}' does not exist") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise UsageError(f"config file '{path}' is not readable JSON: {exc}") from None
        if not isinstance(data, dict):
            raise UsageError(f"config file '{path}' must hold a JSON object")
        return cls.from_dict(data)


def env_kwargs(config: TrainConfig, stage: str) -> dict[str, Any]:
    """``Toss-v0``'s keyword arguments for a stage of the run."""
    return {
        "object_name": config.object_name,
        "size_mm": config.size_mm,
        "paper_state": config.paper_state,
        "cpattern": config.cpattern,
        # A fixed C-pattern says what is around the slot already.
        "neighbours": config.neighbours or stage != "main" or config.cpattern is not None,
        "fill": CROWD_FILL if stage == "crowd" else config.fill,
        "observe_neighbours": config.observe_neighbours or config.crowd,
        "arm": config.arm,
        # The touch head learns from the open container's tosses, where no box altered them.
        "cell_hits": config.crowd and config.crowd_touch and stage == "main",
        "reward_config": replace(config.reward, mode="prior" if stage == "prior" else "main"),
        "episode_length": config.episode_length,
    }


def _toss_env(**kwargs: Any):
    """``Toss-v0``, for SB3's ``make_vec_env`` (a module-level function: picklable)."""
    import multiprocessing
    import signal

    from sb3_toss.envs.toss_env import TossEnv

    if multiprocessing.parent_process() is not None:
        # A simulator in a subprocess: Ctrl-C is the main process's to handle (it saves
        # the checkpoint, then closes us); dying of it first would break the pipes.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return TossEnv(**kwargs)


def make_vec_env(config: TrainConfig, stage: str, seed_offset: int = 0):
    """The stage's simulators through SB3's ``make_vec_env`` (each in a ``Monitor``;
    subprocesses when ``n_envs > 1``)."""
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    return sb3_make_vec_env(
        _toss_env,
        n_envs=config.n_envs,
        seed=config.seed + seed_offset,
        env_kwargs=env_kwargs(config, stage),
        vec_env_cls=SubprocVecEnv if config.n_envs > 1 else DummyVecEnv,
    )


def policy_kwargs(config: TrainConfig, obj) -> dict[str, Any]:
    """The ``policy_kwargs`` of ``config``'s model for box ``obj``."""
    critic = config.head in ("critic", "landing")
    kwargs: dict[str, Any] = {
        "net_arch": list(config.net_arch),
        "dueling": config.dueling,
        "head": "critic" if critic else config.head,
    }
    if not critic:  # the other heads read the bins only
        return kwargs
    if config.action_features:
        kwargs["action_features"] = config.action_features
    if config.aimed_search:
        from sb3_toss.envs.ballistic import aimed_starts_spec

        kwargs["search_starts"] = aimed_starts_spec(obj, paper_state=config.paper_state)
        kwargs["starts_in_training"] = config.aimed_training or config.head == "landing"
    kwargs["candidates"] = config.train_candidates
    if config.train_candidates != config.search_candidates:
        # Acting (and the crowd stage's proposals) search all of search_candidates.
        kwargs["act_candidates"] = config.search_candidates
    if config.critics != 1:  # else left to the network's default, as saved before
        kwargs["n_critics"] = config.critics
    if config.head == "landing":
        # Aimed starts without coordinate ascent: the ascent finds where the landing model
        # is wrong rather than better tosses (benchmarks/landing_head.py).
        kwargs.update(landing={}, sweeps=0)
        if config.crowd:
            kwargs["crowd"] = {"k": config.crowd_k, "value": config.crowd_value}
            if config.crowd_touch:  # else as saved before the touch head
                kwargs["crowd"]["touch"] = True
            if config.crowd_pick != "ranker":
                kwargs["crowd"]["pick"] = config.crowd_pick
            if config.playbook:
                from sb3_toss.envs.scene import COLS, ROWS

                kwargs["crowd"]["playbook"] = [ROWS, COLS]
                if config.playbook_diagonal:  # else as saved before the diagonal entries
                    kwargs["crowd"]["diagonal"] = True
                if config.playbook_open:  # else as saved before the open container's
                    kwargs["crowd"]["open"] = True
    return kwargs


def build_model(config: TrainConfig, env, tensorboard_log: str | None = None, stage: str = "main"):
    from sb3_toss.bdqn import BranchingDQN

    buffer: dict[str, Any] = {}
    landing = config.head == "landing"
    if landing:
        from sb3_toss.envs.landing import LandingReplayBuffer

        buffer = {"replay_buffer_class": LandingReplayBuffer}
        if stage == "crowd":
            # Among boxes a toss must also leave them in place; in the open container (the
            # main stage) the two labels are the same.
            buffer["replay_buffer_kwargs"] = {"label": "success"}
    elif config.relabel > 0 and stage == "main":
        from sb3_toss.envs.relabel import RelabelReplayBuffer

        relabeller = env.env_method("relabeller", indices=[0])[0]
        buffer = {
            "replay_buffer_class": RelabelReplayBuffer,
            "replay_buffer_kwargs": {
                "relabeller": relabeller,
                "relabel_ratio": config.relabel,
            },
        }

    obj = (
        custom_object(*config.size_mm)
        if config.size_mm is not None
        else get_object(config.object_name)
    )
    model = BranchingDQN(
        "MlpPolicy",
        env,
        **config.algo_kwargs(),
        # The same gradient steps per toss whatever the number of parallel simulators.
        gradient_steps=config.gradient_steps * config.n_envs,
        policy_kwargs=policy_kwargs(config, obj),
        crowd_training=stage == "crowd",
        train_while_stepping=config.train_while_stepping,
        tensorboard_log=tensorboard_log,
        seed=config.seed,
        device="cpu",
        **buffer,
    )
    # Saved with the model (plain JSON), so a model given for the wrong box is refused; the
    # action grid it records, BranchingDQN took from the env.
    from sb3_toss.models import TOSS_OBJECT

    setattr(model, TOSS_OBJECT, {"name": obj.name, "size_mm": [round(v, 3) for v in obj.size_mm]})
    return model


@dataclass
class Progress:
    """What a checkpoint says about where the run stopped.

    :param stage: the stage to continue
    :param timesteps: tosses of that stage done
    :param finished: the whole run has finished
    :param model: the checkpoint's model file (in ``checkpoint/``), if the stage has begun
    :param replay_buffer: its replay buffer file
    :param log_bytes: length of ``rewards.csv`` when the checkpoint was taken: rows after
        it are tosses the checkpoint does not have, removed on resume
    """

    stage: str = "prior"
    timesteps: int = 0
    finished: bool = False
    model: str | None = None
    replay_buffer: str | None = None
    log_bytes: int | None = None

    def save(self, path: Path) -> None:
        # Written whole, then renamed: a kill leaves the old state or the new, never half.
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(asdict(self)) + "\n")
        os.replace(tmp, path)

    @classmethod
    def load(cls, path: Path) -> Progress:
        try:
            return cls(**json.loads(path.read_text()))
        except (OSError, UnicodeDecodeError, ValueError, TypeError) as exc:
            raise UsageError(f"'{path}' is not a run's checkpoint state: {exc}") from None


class _Checkpointer:
    """Saves model, replay buffer and progress into ``run_dir/checkpoint``.

    Each checkpoint's files are named by its timestep and ``state.json``, replaced
    atomically once they are complete, names the current ones: a run killed at any moment
    resumes from a whole checkpoint whose toss count matches the log it truncates to.
    """

    def __init__(self, run_dir: Path) -> None:
        self.dir = run_dir / "checkpoint"
        self.log = run_dir / "rewards.csv"

    @property
    def state_path(self) -> Path:
        return self.dir / "state.json"

    def _log_bytes(self) -> int:
        return self.log.stat().st_size if self.log.exists() else 0

    def save(self, model, stage: str, reward_log) -> None:
        from sb3_toss.models import save_buffer

        reward_log.flush()  # the log holds every toss up to the checkpoint, no more
        self.dir.mkdir(parents=True, exist_ok=True)
        steps = int(model.num_timesteps)
        names = (f"model_{stage}_{steps}_steps.zip", f"replay_buffer_{stage}_{steps}_steps.npz")
        model.save(self.dir / names[0])
        save_buffer(model.replay_buffer, self.dir / names[1])
        Progress(stage, steps, False, *names, self._log_bytes()).save(self.state_path)
        self._remove_all_but(names)

    def start(self, stage: str) -> None:
        """A new run: even a kill before the first checkpoint can be resumed."""
        self.finish_stage(stage, stage)

    def finish_stage(self, next_stage: str | None, stage: str) -> None:
        """The stage's model is saved: the checkpoint points at the next stage's start."""
        self.dir.mkdir(parents=True, exist_ok=True)
        progress = Progress(next_stage or stage, 0, next_stage is None, None, None)
        progress.log_bytes = self._log_bytes()
        progress.save(self.state_path)
        self._remove_all_but(())

    def _remove_all_but(self, keep: tuple[str, ...]) -> None:
        for path in self.dir.iterdir():
            if path.name not in keep and path.name != "state.json":
                path.unlink()

    def load(self) -> Progress | None:
        """The checkpoint's progress, the reward log cut back to it."""
        if not self.state_path.exists():
            return None
        state = Progress.load(self.state_path)
        if state.log_bytes is not None and self._log_bytes() > state.log_bytes:
            with self.log.open("r+b") as f:
                f.truncate(state.log_bytes)
        return state


def _callbacks(
    config: TrainConfig,
    run_dir: Path,
    stage: str,
    checkpointer: _Checkpointer,
    extra: list | None = None,
):
    from stable_baselines3.common.callbacks import BaseCallback, CallbackList

    from sb3_toss.callbacks import RewardCurveCallback

    class _Periodic(BaseCallback):
        """A checkpoint each time the stage's toss count passes a multiple of the period
        (the same points whether or not the run was resumed)."""

        def _on_training_start(self) -> None:
            self._last = self.num_timesteps

        def _on_step(self) -> bool:
            every = config.checkpoint_every
            if every and self.num_timesteps // every > self._last // every:
                self._last = self.num_timesteps
                checkpointer.save(self.model, stage, log)
            return True

    # The reward log is returned too: an interrupted run checkpoints it before re-raising.
    log = RewardCurveCallback(run_dir / "rewards.csv", stage=stage)
    return CallbackList([log, _Periodic(), *(extra or [])]), log


def crowd_must_stop(
    elapsed: float, step_time: float, playbook: float, budget: float, reserve: float = END_RESERVE
) -> bool:
    """Whether the crowd stage ends now under a time budget: after one more step of
    ``step_time`` seconds the run would have taken ``elapsed + step_time``, and the playbook
    built for the stage's tosses then (``playbook`` seconds, :func:`playbook_seconds`) and
    the ``reserve`` after it would end the run after ``budget`` seconds."""
    return elapsed + step_time + playbook + reserve > budget


def playbook_most_tosses(config: TrainConfig, crowd_tosses: int) -> int:
    """The most tosses the run's playbook can make after ``crowd_tosses`` crowd tosses
    (:func:`~sb3_toss.envs.playbook.most_tosses` for the run's playbook settings)."""
    from sb3_toss.envs.playbook import ROUNDS, most_tosses

    return most_tosses(
        crowd_tosses,
        config.playbook_rounds or ROUNDS,
        lobs=config.playbook_lobs,
        diagonal=config.playbook_diagonal,
        model_candidate=config.playbook_model,
    )


def playbook_seconds(
    config: TrainConfig, crowd_tosses: int, toss_time: float, share: float = PLAYBOOK_TOSS_SHARE
) -> float:
    """The time budget's estimate of the playbook's seconds after ``crowd_tosses`` crowd
    tosses of ``toss_time`` seconds each (the stage's pace so far): ``share`` of that pace
    for each toss the playbook can make at most (:func:`playbook_most_tosses`). Per toss
    rather than per second of the stage, since the playbook's rounds grow in steps with the
    stage's length."""
    return share * playbook_most_tosses(config, crowd_tosses) * toss_time


def _crowd_budget(config: TrainConfig, started: float, budget: float, total: int):
    """A callback that ends the crowd stage of ``total`` tosses where :func:`crowd_must_stop`
    says so (then its ``stopped`` is true), ``started`` being the run's
    ``time.perf_counter()`` at its start."""
    from stable_baselines3.common.callbacks import BaseCallback

    class _CrowdBudget(BaseCallback):
        stopped = False

        def _on_training_start(self) -> None:
            self._start = time.perf_counter()

        def _on_step(self) -> bool:
            now = time.perf_counter()
            crowd = now - self._start
            n_envs = self.training_env.num_envs
            step = crowd / self.n_calls  # SB3 counts this callback's steps: n_calls
            # The stage's tosses after one more step, those before a resume included.
            after = min(total, self.num_timesteps + n_envs)
            pace = step / n_envs
            playbook = playbook_seconds(config, after, pace) if config.playbook else 0.0
            if crowd_must_stop(now - started, step, playbook, budget):
                self.stopped = True
                return False
            return True

    return _CrowdBudget()


def _close(env) -> None:
    """Close a VecEnv, also after Ctrl-C cut a step short: SB3's SubprocVecEnv then waits
    for one reply per simulator, and one already received would never come (a hang)."""
    if getattr(env, "waiting", False):
        for remote in env.remotes:
            if remote.poll(2.0):  # a step in flight finishes and replies within a toss
                remote.recv()
        env.waiting = False
    env.close()


def _playbook_stage(
    config: TrainConfig, run_dir: Path, progress_bar: bool, model, crowd_tosses: int
) -> None:
    """The end of the crowd stage with a playbook: the playbook of the model the crowd stage
    saved (its ranker's choices are the candidates, or without ``playbook_ranked`` the
    critic's), sized for the stage's ``crowd_tosses``,
    put into ``model`` and written into ``model.zip``, its log into ``playbook.csv``."""
    from sb3_toss.envs.playbook import ROUNDS, build_playbook, combinations, scaled

    candidates, rounds = scaled(crowd_tosses, config.playbook_rounds or ROUNDS)
    _book_stage(
        config,
        run_dir,
        progress_bar,
        model,
        "playbook",
        len(combinations(diagonal=config.playbook_diagonal)),
        build_playbook,
        rounds=rounds,
        candidates=candidates,
        lobs=candidates if config.playbook_lobs else 0,
        diagonal=config.playbook_diagonal,
        model_candidate=config.playbook_model,
        ranked=config.playbook_ranked,
    )


def _open_book_stage(config: TrainConfig, run_dir: Path, progress_bar: bool, model) -> None:
    """The end of the main stage with an open container's book: its entries for the model
    the main stage saved, put into ``model`` and written into ``model.zip``, the halving's
    log into ``open_book.csv``. Before the crowd stage, whose time budget then counts it."""
    from sb3_toss.envs.playbook import OPEN_FULL_AT, OPEN_ROUNDS, build_open_book, scaled
    from sb3_toss.envs.scene import COLS, ROWS

    main_tosses = config.episodes * config.episode_length
    candidates, rounds = scaled(main_tosses, config.playbook_rounds or OPEN_ROUNDS, OPEN_FULL_AT)
    _book_stage(
        config,
        run_dir,
        progress_bar,
        model,
        "open_book",
        ROWS * COLS,
        build_open_book,
        rounds=rounds,
        candidates=candidates,
        ranked=config.playbook_ranked,
    )


def _book_stage(
    config: TrainConfig,
    run_dir: Path,
    progress_bar: bool,
    model,
    name: str,
    n_slots: int,
    build,
    **build_kwargs,
) -> None:
    """Build a book with ``build`` from the ``model.zip`` in ``run_dir``, in the main stage's
    scene, under a progress bar over its ``n_slots``; then put it into both networks'
    buffer ``name``, its halving's log into ``<name>.csv`` and the model into ``model.zip``."""
    import pandas as pd
    import torch as th

    from sb3_toss.envs.playbook import LOG_COLUMNS

    kwargs = {k: v for k, v in env_kwargs(config, "main").items() if k != "reward_config"}
    start = time.perf_counter()
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=n_slots, desc=name.replace("_", " "), unit="slot")
    try:
        book, log = build(
            str(run_dir / "model.zip"),
            kwargs,
            config.seed,
            config.n_envs,
            on_done=None if bar is None else lambda done, total: bar.update(1),
            **build_kwargs,
        )
    finally:
        if bar is not None:
            bar.close()
    for net in (model.q_net, model.q_net_target):
        getattr(net, name).copy_(th.as_tensor(book))
    frame = pd.DataFrame(log, columns=list(LOG_COLUMNS))
    frame.to_csv(run_dir / f"{name}.csv", index=False)
    model.save(run_dir / "model.zip")
    log_time(run_dir, name, time.perf_counter() - start, int(frame["tosses"].sum()))


def log_time(run_dir: Path, part: str, seconds: float, tosses: int) -> None:
    """Append a part of the run to its ``timings.csv`` (:data:`TIMING_COLUMNS`)."""
    path = Path(run_dir) / "timings.csv"
    new = not path.exists()
    with path.open("a") as f:
        if new:
            f.write(",".join(TIMING_COLUMNS) + "\n")
        f.write(f"{part},{seconds:.2f},{tosses}\n")


def check_new_run(run_dir: str | Path) -> None:
    """Refuse to start a run in a folder that holds one (its log would mix two runs)."""
    held = [name for name in RUN_FILES if (Path(run_dir) / name).exists()]
    if held:
        raise UsageError(
            f"run folder '{run_dir}' holds a run ({held[0]}): continue it with --resume, "
            "replace it with --overwrite, or give another --run-dir"
        )


def train(
    config: TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    progress_bar: bool = True,
    callback_factory: Callable[[str], list] | None = None,
    verbose: int = 0,
    tensorboard_log: str | Path | None = None,
):
    """Run the protocol: prior-knowledge stage, then the main reward from its weights.

    :param config: the run's configuration
    :param run_dir: folder for everything the run writes
    :param resume: continue from ``run_dir/checkpoint`` (replay buffer included)
    :param overwrite: remove a previous run's files (:data:`RUN_FILES`) first; without it
        (or ``resume``) a folder holding a run is refused
    :param progress_bar: show SB3's progress bar
    :param callback_factory: extra SB3 callbacks per stage (used by the Optuna objective)
    :param verbose: SB3 verbosity
    :param tensorboard_log: TensorBoard folder (default ``run_dir/tb``)
    :return: the trained :class:`~sb3_toss.bdqn.BranchingDQN`
    """
    from sb3_toss.callbacks import plot_reward_curve
    from sb3_toss.models import load_buffer, restore

    started = time.perf_counter()
    run_dir = Path(run_dir)
    if not resume:
        if overwrite:
            for name in RUN_FILES:
                path = run_dir / name
                if path.is_dir():
                    shutil.rmtree(path)
                else:
                    path.unlink(missing_ok=True)
        check_new_run(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config.save(run_dir / "config.json")
    checkpointer = _Checkpointer(run_dir)
    state = checkpointer.load() if resume else None
    if resume and state is None:
        raise UsageError(f"nothing to resume in '{run_dir}': no checkpoint/state.json")
    if state is not None and state.finished:
        raise UsageError(f"nothing to resume in '{run_dir}': the run has finished")
    tb = str(tensorboard_log if tensorboard_log is not None else run_dir / "tb")
    stages = [s for s in STAGES if config.stage_timesteps(s) > 0]
    if state is None:
        checkpointer.start(stages[0])
    model = None
    for index, stage in enumerate(stages):
        if state is not None and STAGES.index(stage) < STAGES.index(state.stage):
            continue  # finished before the interruption
        env = make_vec_env(config, stage, seed_offset=1000 * index)
        total = config.stage_timesteps(stage)
        done = 0
        try:
            previous = model
            model = build_model(config, env, tensorboard_log=tb, stage=stage)
            if state is not None and state.stage == stage and state.model is not None:
                # Nothing in the checkpoint is unpickled (sb3_toss.models).
                restore(model, checkpointer.dir / state.model)
                load_buffer(model.replay_buffer, checkpointer.dir / state.replay_buffer)
                done = int(model.num_timesteps)
            elif previous is not None:
                # The main stage starts from the prior-knowledge weights (paper III).
                model.set_parameters(previous.get_parameters(), exact_match=True)
            elif stage != "prior" and (run_dir / PREVIOUS[stage]).exists():
                # Resumed at the start of a stage: the stage before it saved its weights.
                model.set_parameters(str(run_dir / PREVIOUS[stage]), exact_match=True, device="cpu")
            state = None
            extra = list(callback_factory(stage) or []) if callback_factory else []
            budget = None
            if stage == "crowd" and config.time_budget is not None:
                budget = _crowd_budget(config, started, config.time_budget, total)
                extra.append(budget)
            callbacks, reward_log = _callbacks(config, run_dir, stage, checkpointer, extra)
            learn_start = time.perf_counter()
            try:
                model.learn(
                    total_timesteps=max(0, total - done),
                    callback=callbacks,
                    reset_num_timesteps=done == 0,
                    tb_log_name=stage,
                    progress_bar=progress_bar,
                )
            except BaseException:
                # Ctrl-C or a crash: keep what the run had, then let the caller report it.
                checkpointer.save(model, stage, reward_log)
                raise
            log_time(run_dir, stage, time.perf_counter() - learn_start, model.num_timesteps - done)
            # The crowd stage's model is the run's: acting, it explores no more.
            model.crowd_training = False
            model.save(run_dir / ("prior.zip" if stage == "prior" else "model.zip"))
            if stage == "main" and config.playbook and config.playbook_open:
                # Before the stage counts as finished: a resume builds it again.
                _open_book_stage(config, run_dir, progress_bar, model)
            if stage == "crowd":
                tosses = min(int(model.num_timesteps), total)
                if budget is not None and budget.stopped:
                    print(
                        f"time budget {config.time_budget:g} s: the crowd stage stopped after "
                        f"{tosses} of its {total} tosses"
                        + ("; its playbook is built for them" if config.playbook else ""),
                        file=sys.stderr,
                    )
                if config.playbook:
                    # Before the stage counts as finished: a resume builds it again.
                    _playbook_stage(config, run_dir, progress_bar, model, tosses)
            # The checkpoint now points at the start of the next stage (or the end).
            checkpointer.finish_stage(stages[index + 1] if index + 1 < len(stages) else None, stage)
        finally:
            _close(env)
    if (run_dir / "rewards.csv").exists():
        plot_reward_curve(
            run_dir / "rewards.csv", run_dir / "reward_curve.png", title=f"{config.label}"
        )
    return model
