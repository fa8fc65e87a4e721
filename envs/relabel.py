"""Hindsight for tosses: what a logged toss would have scored had it been aimed elsewhere.

Joint 1 only turns the swing plane (joints 2-4 always swing in it), so the same action aimed at
another slot lands at the same place *in the swing plane's frame*: the same distance along the
plane, the same offset across it, the same roll and yaw. Aiming puts the plane through the
target's centre, so a toss that landed ``dx`` beyond slot ``T`` and ``dy`` beside it would
have landed ``dx + s(T) - s(T')`` beyond slot ``T'`` and ``dy`` beside it, where ``s`` is the
target's distance along its plane (:func:`~sb3_toss.envs.robot.plane_distance`).

What a relabelled toss cannot know: the walls and neighbours around the other slot (the box
met those of the slot it was aimed at), and whether it would have stayed on the shelf there
(its landing height is kept). The reward (eqs. 2-5) reads only the release, the rotations and
the landing errors and height, so it is recomputed exactly, through :mod:`sb3_toss.reward`,
for everything but those.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.vec_env import VecNormalize

from sb3_toss.errors import UsageError
from sb3_toss.objects import BoxObject
from sb3_toss.outcome import TossOutcome
from sb3_toss.reward import RewardConfig, main_rewards, reward_terms

from .robot import plane_distance
from .scene import ARM_BASE_XY, Grid

#: The ``info`` entries a relabelled toss is rebuilt from, in the buffer's column order
LANDING_KEYS = ("released", "dx_signed", "dy_signed", "d_z", "theta_roll", "theta_yaw")


class Landing(NamedTuple):
    """A landing in the aimed slot's frame (metres, degrees), as ``info`` reports it."""

    released: bool
    dx_signed: float
    dy_signed: float
    d_z: float
    theta_roll: float
    theta_yaw: float


@dataclass(frozen=True)
class TossRelabeller:
    """Observation targets and rewards of ``Toss-v0`` tosses aimed at another slot.

    :param obj: the object tossed (the grid's slots are sized for it)
    :param reward_config: the reward the env gives
    """

    obj: BoxObject
    reward_config: RewardConfig

    @cached_property
    def grid(self) -> Grid:
        return Grid(self.obj)

    @property
    def n_slots(self) -> int:
        return self.grid.rows * self.grid.cols

    def slot(self, index: int) -> tuple[int, int]:
        """Slot number ``index`` (row-major) as (row, col)."""
        return divmod(int(index), self.grid.cols)

    def index(self, slot: tuple[int, int]) -> int:
        """The slot number of ``slot``."""
        return int(slot[0]) * self.grid.cols + int(slot[1])

    def target_code(self, slot: tuple[int, int]) -> np.ndarray:
        """The two target entries of the observation for ``slot``."""
        grid = self.grid
        (x0, y0), (sx, sy) = grid.inner_min, grid.inner_size
        return (2.0 * (grid.slot_center(*slot) - (x0, y0)) / (sx, sy) - 1.0).astype(np.float32)

    def slot_index(self, target_code: np.ndarray) -> int:
        """The slot number whose target entries are ``target_code``."""
        grid = self.grid
        (x0, y0), (sx, sy) = grid.inner_min, grid.inner_size
        xy = (np.asarray(target_code, dtype=float) + 1.0) / 2.0 * (sx, sy) + (x0, y0)
        return self.index(grid.slot_of(xy))

    @cached_property
    def codes(self) -> np.ndarray:
        """Target entries of every slot, by slot number: shape (n_slots, 2)."""
        return np.stack([self.target_code(self.slot(i)) for i in range(self.n_slots)])

    @cached_property
    def plane(self) -> np.ndarray:
        """Every slot's distance along its swing plane, by slot number (m)."""
        centres = (self.grid.slot_center(*self.slot(i)) for i in range(self.n_slots))
        return np.array([plane_distance(c, ARM_BASE_XY) for c in centres])

    def moved(self, landing: Landing, slot: tuple[int, int], new_slot: tuple[int, int]) -> Landing:
        """``landing`` of a toss aimed at ``slot``, as seen from ``new_slot`` had the same
        action been aimed there."""
        shift = self.plane[self.index(slot)] - self.plane[self.index(new_slot)]
        return landing._replace(dx_signed=landing.dx_signed + float(shift))

    def reward(self, landing: Landing) -> float:
        """The env's reward for ``landing`` (contacts unknown, so counted as none)."""
        outcome = TossOutcome(
            released=bool(landing.released),
            d_x=abs(landing.dx_signed),
            d_y=abs(landing.dy_signed),
            d_z=landing.d_z,
            theta_roll=landing.theta_roll,
            theta_yaw=landing.theta_yaw,
        )
        return float(reward_terms(outcome, self.reward_config)["reward"])

    def rewards(self, landings: np.ndarray) -> np.ndarray:
        """:meth:`reward` of many landings at once: rows of :data:`LANDING_KEYS`."""
        columns = np.asarray(landings, dtype=np.float64).T
        return main_rewards(columns[0] != 0.0, *columns[1:], cfg=self.reward_config)


class RelabelReplayBuffer(ReplayBuffer):
    """A replay buffer for ``Toss-v0`` that aims part of every minibatch at other slots.

    Besides SB3's entries it keeps each toss's landing (:data:`LANDING_KEYS` from ``info``).
    When sampled, a share ``relabel_ratio`` of the minibatch gets a slot drawn uniformly from
    the grid in place of its own: the target entries of its observation and next observation
    (the episode goes on aiming there) and the reward are rewritten by ``relabeller``. The
    other transitions are returned as stored. Only for the target-conditioned observation
    (the last two entries are the target).

    :param relabeller: the env's :class:`TossRelabeller` (``TossEnv.relabeller()``)
    :param relabel_ratio: share of each minibatch aimed elsewhere, in [0, 1]
    :param free_only: relabel only tosses whose box touched no wall and no neighbour (their
        landing is the one most likely to be the same elsewhere); the others keep their slot
    :param achieved_ratio: share of the relabelled rows aimed at the slot the box landed
        nearest (a random column, the row whose distance along the plane is closest to the
        landing's: HER's achieved goal) rather than at a uniformly drawn slot
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        relabeller: TossRelabeller | None = None,
        relabel_ratio: float = 0.5,
        free_only: bool = False,
        achieved_ratio: float = 0.0,
    ) -> None:
        if relabeller is None:
            raise UsageError("RelabelReplayBuffer needs a relabeller (TossEnv.relabeller())")
        if not 0.0 <= float(relabel_ratio) <= 1.0:
            raise UsageError(f"relabel_ratio={relabel_ratio} must be in [0, 1]")
        if not 0.0 <= float(achieved_ratio) <= 1.0:
            raise UsageError(f"achieved_ratio={achieved_ratio} must be in [0, 1]")
        if optimize_memory_usage:
            raise UsageError("RelabelReplayBuffer keeps next observations: no memory optimising")
        if observation_space.shape != (6,):
            raise UsageError(
                f"relabelling needs the target-conditioned observation (6 values), "
                f"got shape {observation_space.shape}"
            )
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=n_envs,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.relabeller = relabeller
        self.relabel_ratio = float(relabel_ratio)
        self.landings = np.zeros((self.buffer_size, self.n_envs, len(LANDING_KEYS)), np.float32)
        self.slots = np.zeros((self.buffer_size, self.n_envs), np.int64)
        self.free_only = bool(free_only)
        self.achieved_ratio = float(achieved_ratio)
        self.free = np.zeros((self.buffer_size, self.n_envs), bool)

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        self.landings[self.pos] = [[float(info[k]) for k in LANDING_KEYS] for info in infos]
        self.slots[self.pos] = [self.relabeller.slot_index(o[-2:]) for o in np.asarray(obs)]
        self.free[self.pos] = [
            info.get("neighbour_contacts", 0) == 0 and info.get("wall_contacts", 0) == 0
            for info in infos
        ]
        super().add(obs, next_obs, action, reward, done, infos)

    def _achieved_slots(self, old: np.ndarray, dx_signed: np.ndarray) -> np.ndarray:
        """For tosses aimed at slots ``old`` that landed ``dx_signed`` beyond them: a slot in
        a random column, in the row nearest the landing along the plane."""
        grid = self.relabeller.grid
        plane = self.relabeller.plane.reshape(grid.rows, grid.cols)
        landed = self.relabeller.plane[old] + dx_signed
        cols = np.random.randint(0, grid.cols, size=len(old))  # noqa: NPY002
        rows = np.abs(plane[:, cols] - landed).argmin(axis=0)
        return rows * grid.cols + cols

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> ReplayBufferSamples:
        # As SB3's ReplayBuffer, with the env index kept for the landing look-up. NumPy's
        # global generator, as SB3's buffers use: set_random_seed() seeds it.
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        obs = self.observations[batch_inds, env_indices, :].copy()
        next_obs = self.next_observations[batch_inds, env_indices, :].copy()
        rewards = self.rewards[batch_inds, env_indices].copy()
        relabel = np.random.random(len(batch_inds)) < self.relabel_ratio  # noqa: NPY002
        if self.free_only:
            relabel &= self.free[batch_inds, env_indices]
        if relabel.any():
            rows = np.flatnonzero(relabel)
            old = self.slots[batch_inds[rows], env_indices[rows]]
            new = np.random.randint(0, self.relabeller.n_slots, size=len(rows))  # noqa: NPY002
            landings = self.landings[batch_inds[rows], env_indices[rows]].copy()
            plane = self.relabeller.plane
            if self.achieved_ratio > 0.0:
                achieved = np.random.random(len(rows)) < self.achieved_ratio  # noqa: NPY002
                new[achieved] = self._achieved_slots(old[achieved], landings[achieved, 1])
            # TossRelabeller.moved, on the whole minibatch at once.
            landings[:, 1] += plane[old] - plane[new]
            rewards[rows] = self.relabeller.rewards(landings)
            obs[rows, -2:] = self.relabeller.codes[new]
            next_obs[rows, -2:] = self.relabeller.codes[new]
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        data = (
            self._normalize_obs(obs, env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(next_obs, env),
            dones.reshape(-1, 1),
            self._normalize_reward(rewards.reshape(-1, 1), env),
        )
        return ReplayBufferSamples(*tuple(map(self.to_torch, data)))
