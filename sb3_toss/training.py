"""The Tossing Motion Generator's training protocol: prior-knowledge stage, then main.

``sb3-toss train`` and the Optuna objective both build a :class:`TrainConfig` and call
:func:`train`. A run folder holds::

    config.json        the configuration (``sb3-toss train --config`` reads it back)
    prior.zip          the model after the prior-knowledge stage
    model.zip          the final model
    rewards.csv        one row per toss: reward, measurements, grasp, C-pattern
    reward_curve.png   total reward per episode and its moving mean (paper Fig. 5a)
    tb/                TensorBoard logs
    checkpoint/        model + replay buffer + progress, written on a schedule and on
                       Ctrl-C or a crash; ``--resume`` continues from it
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from sb3_toss.objects import custom_object, get_object
from sb3_toss.reward import RewardConfig

STAGES = ("prior", "main")


#: The paper's learner (branching heads, gamma 0.8, no relabelling, eq. 1's exploration with
#: epsilon falling over the whole run): ``sb3-toss train --paper-learner``, or these
#: settings in a config file
PAPER_LEARNER: dict[str, Any] = {
    "head": "branching",
    "gamma": 0.8,
    "relabel_ratio": 0.0,
    "branch_exploration": "joint",
    "exploration_fraction": 1.0,
}


DEFAULT_RELABEL_RATIO = 0.8


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (defaults: the paper's protocol, with the
    learner that measures best: the action-in critic, gamma 0, hindsight relabelling and
    per-factor exploration over the first half of each stage; see ``PAPER_LEARNER``).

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
        a C-pattern drawn uniformly from the 12 for every episode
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
    :param head: Q-heads, ``"branching"`` (the paper's), ``"sequential"`` or ``"critic"``
        (see :class:`~sb3_toss.bdqn.policies.BranchingQNetwork`)
    :param relabel_ratio: share of every main-stage minibatch aimed at another slot in
        hindsight (:class:`~sb3_toss.envs.relabel.RelabelReplayBuffer`); target-conditioned
        observation only; ``None`` (default): 0.8, or 0 with ``paper_state``; 0 turns it off
    :param td_target: ``"mean"`` (BDQ) or ``"independent"``
    :param branch_exploration: ``"joint"`` (paper eq. 1) or ``"independent"`` (default:
        every factor random with probability epsilon on its own)
    :param gradient_steps: gradient steps per toss
    :param checkpoint_every: tosses between checkpoints (0: only on interruption)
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
    head: str = "critic"
    relabel_ratio: float | None = None
    td_target: str = "mean"
    branch_exploration: str = "independent"
    gradient_steps: int = 1
    checkpoint_every: int = 3000

    def __post_init__(self) -> None:
        if self.size_mm is not None:
            object.__setattr__(self, "size_mm", tuple(float(v) for v in self.size_mm))
            custom_object(*self.size_mm)
        else:
            get_object(self.object_name)
        object.__setattr__(self, "net_arch", tuple(int(v) for v in self.net_arch))
        if self.cpattern is not None:
            from sb3_toss.patterns import parse_cpattern

            pattern = parse_cpattern(self.cpattern)
            if self.paper_state and pattern.n_walls:
                # The paper state's one slot is inside the grid: no walls around it.
                raise ValueError(
                    f"cpattern={self.cpattern!r} has walls; the paper state's slot has none"
                )
        if self.arm not in ("hand", "full"):  # the settings of World(arm=...)
            raise ValueError(f"arm={self.arm!r}: expected 'hand' or 'full'")
        from sb3_toss.bdqn.policies import HEADS

        if self.head not in HEADS:
            raise ValueError(f"head={self.head!r}: expected one of {', '.join(map(repr, HEADS))}")
        if self.head != "branching" and self.dueling:
            raise ValueError("dueling=True needs head='branching'")
        ratio = self.relabel_ratio
        if ratio is not None and (
            isinstance(ratio, bool)
            or not isinstance(ratio, (int, float))
            or not 0.0 <= ratio <= 1.0
        ):
            raise ValueError(f"relabel_ratio={ratio!r} must be in [0, 1]")
        if ratio and self.paper_state:
            raise ValueError(
                f"relabel_ratio={self.relabel_ratio} needs the target in the observation: "
                "paper_state=False"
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
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name}={value!r} must be a positive integer")
        if self.prior_episodes is not None and (
            not isinstance(self.prior_episodes, int) or self.prior_episodes < 0
        ):
            raise ValueError(f"prior_episodes={self.prior_episodes!r} must be 0 or more")
        for name in ("learning_starts", "target_update_interval", "checkpoint_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be 0 or more")
        if not 0.0 < self.learning_rate < 1.0:
            raise ValueError(f"learning_rate={self.learning_rate} must be in (0, 1)")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma={self.gamma} must be in [0, 1]")
        if not 0.0 < self.exploration_fraction <= 1.0:
            raise ValueError(f"exploration_fraction={self.exploration_fraction} must be in (0, 1]")
        if not 0.0 <= self.exploration_final_eps <= self.exploration_initial_eps <= 1.0:
            raise ValueError(
                f"exploration_final_eps={self.exploration_final_eps} and "
                f"exploration_initial_eps={self.exploration_initial_eps} must satisfy "
                "0 <= final <= initial <= 1"
            )

    @property
    def relabel(self) -> float:
        """The share of main-stage minibatches relabelled (``relabel_ratio`` resolved)."""
        if self.relabel_ratio is not None:
            return float(self.relabel_ratio)
        return 0.0 if self.paper_state else DEFAULT_RELABEL_RATIO

    @property
    def n_prior_episodes(self) -> int:
        if self.prior_episodes is not None:
            return self.prior_episodes
        return max(1, self.episodes // 10)

    def stage_timesteps(self, stage: str) -> int:
        episodes = self.n_prior_episodes if stage == "prior" else self.episodes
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
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown training setting(s): {', '.join(unknown)}")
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
            raise ValueError(f"config file '{path}' does not exist") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"config file '{path}' is not readable JSON: {exc}") from None
        if not isinstance(data, dict):
            raise ValueError(f"config file '{path}' must hold a JSON object")
        return cls.from_dict(data)


def make_env_fn(config: TrainConfig, stage: str) -> Callable[[], Any]:
    """A picklable factory of the stage's ``Toss-v0`` (for SubprocVecEnv)."""
    reward = replace(config.reward, mode="prior" if stage == "prior" else "main")
    kwargs = {
        "object_name": config.object_name,
        "size_mm": config.size_mm,
        "paper_state": config.paper_state,
        "cpattern": config.cpattern,
        "arm": config.arm,
        "reward_config": reward,
        "episode_length": config.episode_length,
    }
    return _EnvFactory(kwargs)


class _EnvFactory:
    def __init__(self, kwargs: dict[str, Any]) -> None:
        self.kwargs = kwargs

    def __call__(self):
        from stable_baselines3.common.monitor import Monitor

        from sb3_toss.envs.toss_env import TossEnv

        return Monitor(TossEnv(**self.kwargs))


def make_vec_env(config: TrainConfig, stage: str, seed_offset: int = 0):
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    fns = [make_env_fn(config, stage) for _ in range(config.n_envs)]
    vec = SubprocVecEnv(fns) if config.n_envs > 1 else DummyVecEnv(fns)
    vec.seed(config.seed + seed_offset)
    return vec


def build_model(config: TrainConfig, env, tensorboard_log: str | None = None, stage: str = "main"):
    from sb3_toss.bdqn import BranchingDQN

    buffer: dict[str, Any] = {}
    if config.relabel > 0 and stage == "main":
        from sb3_toss.envs.relabel import RelabelReplayBuffer

        relabeller = env.env_method("relabeller", indices=[0])[0]
        buffer = {
            "replay_buffer_class": RelabelReplayBuffer,
            "replay_buffer_kwargs": {
                "relabeller": relabeller,
                "relabel_ratio": config.relabel,
            },
        }

    return BranchingDQN(
        "MlpPolicy",
        env,
        learning_rate=config.learning_rate,
        gamma=config.gamma,
        batch_size=config.batch_size,
        buffer_size=config.buffer_size,
        learning_starts=config.learning_starts,
        target_update_interval=config.target_update_interval,
        exploration_initial_eps=config.exploration_initial_eps,
        exploration_final_eps=config.exploration_final_eps,
        exploration_fraction=config.exploration_fraction,
        # The same gradient steps per toss whatever the number of parallel simulators.
        gradient_steps=config.gradient_steps * config.n_envs,
        td_target=config.td_target,
        branch_exploration=config.branch_exploration,
        policy_kwargs={
            "net_arch": list(config.net_arch),
            "dueling": config.dueling,
            "head": config.head,
        },
        tensorboard_log=tensorboard_log,
        seed=config.seed,
        device="cpu",
        **buffer,
    )


@dataclass
class Progress:
    """What a checkpoint says about where the run stopped."""

    stage: str = "prior"
    timesteps: int = 0
    finished: bool = False

    def save(self, path: Path) -> None:
        path.write_text(json.dumps(asdict(self)) + "\n")

    @classmethod
    def load(cls, path: Path) -> Progress:
        return cls(**json.loads(path.read_text()))


class _Checkpointer:
    """Saves model, replay buffer and progress into ``run_dir/checkpoint``."""

    def __init__(self, run_dir: Path) -> None:
        self.dir = run_dir / "checkpoint"

    def save(self, model, stage: str) -> None:
        self.dir.mkdir(parents=True, exist_ok=True)
        model.save(self.dir / "model.zip")
        model.save_replay_buffer(self.dir / "replay_buffer.pkl")
        Progress(stage=stage, timesteps=int(model.num_timesteps)).save(self.dir / "state.json")

    @property
    def state(self) -> Path:
        self.dir.mkdir(parents=True, exist_ok=True)
        return self.dir / "state.json"

    def clear(self) -> None:
        for name in ("model.zip", "replay_buffer.pkl"):
            (self.dir / name).unlink(missing_ok=True)

    def load(self) -> Progress | None:
        state = self.dir / "state.json"
        return Progress.load(state) if state.exists() else None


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
        def __init__(self) -> None:
            super().__init__()
            self._last = 0

        def _on_step(self) -> bool:
            every = config.checkpoint_every
            if every and self.num_timesteps - self._last >= every:
                self._last = self.num_timesteps
                checkpointer.save(self.model, stage)
            return True

    # The reward log is returned too: an interrupted run flushes it before re-raising.
    log = RewardCurveCallback(run_dir / "rewards.csv", stage=stage)
    return CallbackList([log, _Periodic(), *(extra or [])]), log


def train(
    config: TrainConfig,
    run_dir: str | Path,
    resume: bool = False,
    progress_bar: bool = True,
    callback_factory: Callable[[str], list] | None = None,
    verbose: int = 0,
):
    """Run the protocol: prior-knowledge stage, then the main reward from its weights.

    :param config: the run's configuration
    :param run_dir: folder for everything the run writes
    :param resume: continue from ``run_dir/checkpoint`` (replay buffer included)
    :param progress_bar: show SB3's progress bar
    :param callback_factory: extra SB3 callbacks per stage (used by the Optuna objective)
    :param verbose: SB3 verbosity
    :return: the trained :class:`~sb3_toss.bdqn.BranchingDQN`
    """
    from sb3_toss.bdqn import BranchingDQN
    from sb3_toss.callbacks import plot_reward_curve

    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    config.save(run_dir / "config.json")
    checkpointer = _Checkpointer(run_dir)
    state = checkpointer.load() if resume else None
    if resume and state is None:
        raise ValueError(f"nothing to resume in '{run_dir}': no checkpoint/state.json")
    if state is not None and state.finished:
        raise ValueError(f"nothing to resume in '{run_dir}': the run has finished")
    tb = str(run_dir / "tb")
    stages = [s for s in STAGES if config.stage_timesteps(s) > 0]
    model = None
    for index, stage in enumerate(stages):
        if state is not None and STAGES.index(stage) < STAGES.index(state.stage):
            continue  # finished before the interruption
        env = make_vec_env(config, stage, seed_offset=1000 * index)
        total = config.stage_timesteps(stage)
        done = 0
        try:
            saved = checkpointer.dir / "model.zip"
            if state is not None and state.stage == stage and saved.exists():
                model = BranchingDQN.load(saved, env=env, device="cpu")
                model.load_replay_buffer(checkpointer.dir / "replay_buffer.pkl")
                done = int(model.num_timesteps)
            else:
                previous = model
                model = build_model(config, env, tensorboard_log=tb, stage=stage)
                if previous is None and stage == "main" and (run_dir / "prior.zip").exists():
                    previous = BranchingDQN.load(run_dir / "prior.zip", device="cpu")
                if previous is not None:
                    # The main stage starts from the prior-knowledge weights (paper III).
                    model.set_parameters(previous.get_parameters(), exact_match=True)
            state = None
            extra = callback_factory(stage) if callback_factory else None
            callbacks, reward_log = _callbacks(config, run_dir, stage, checkpointer, extra)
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
                reward_log.flush()
                checkpointer.save(model, stage)
                raise
            model.save(run_dir / ("prior.zip" if stage == "prior" else "model.zip"))
            # The checkpoint now points at the start of the next stage (or the end).
            checkpointer.clear()
            nxt = stages[index + 1] if index + 1 < len(stages) else None
            Progress(stage=nxt or stage, finished=nxt is None).save(checkpointer.state)
        finally:
            env.close()
    if (run_dir / "rewards.csv").exists():
        plot_reward_curve(
            run_dir / "rewards.csv", run_dir / "reward_curve.png", title=f"{config.label}"
        )
    return model
