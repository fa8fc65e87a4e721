"""A replay buffer that keeps where every toss landed, for the landing critic.

The landing critic (``policy_kwargs={"head": "critic", "landing": {...}}`` of
:class:`~sb3_toss.bdqn.BranchingDQN`) learns where an action puts the box, not what it
scored: its minibatches carry each toss's landing (:data:`LANDING_FIELDS`)
beside SB3's entries. A landing does not depend on the slot aimed at once it is measured
along the swing plane (``Toss-v0``'s ``info["landing_s"]``), so no relabelling is needed:
every toss teaches the model about every slot at the distance where it landed.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.vec_env import VecNormalize

from sb3_toss.errors import UsageError

from .scene import SHELF_HEIGHT

#: The columns of ``LandingSamples.landings``: those the landing critic reads
#: (``sb3_toss.bdqn.LANDING_FIELDS``, the same names in the same order, checked by the tests;
#: this package imports nothing of the learner)
LANDING_FIELDS = ("released", "on_shelf", "landing_s", "dx", "dy", "in_slot")

# A box whose lowest point ends this far below the shelf's top fell off it (the contact
# slop of a box at rest on the shelf is far less).
_FELL_OFF = 0.015


class LandingSamples(NamedTuple):
    """SB3's ``ReplayBufferSamples`` and the tosses' landings, shape (batch, 6); with
    ``Toss-v0(cell_hits=True)``, the tosses' ``info["cell_hits"]`` too, shape (batch, 16)."""

    observations: th.Tensor
    actions: th.Tensor
    next_observations: th.Tensor
    dones: th.Tensor
    rewards: th.Tensor
    discounts: th.Tensor | None
    landings: th.Tensor
    cell_hits: th.Tensor | None = None


#: What the last of :data:`LANDING_FIELDS` may hold: the box rests upright with its centre
#: in the slot (``"in_slot"``), or it does and would also have missed a box standing in
#: every slot beside it (``"fits"``, Toss-v0's ``info["fits"]``), or it does and left every
#: box in the container in its place (``"success"``, the crowd stage's)
LANDING_LABELS = ("in_slot", "fits", "success")


def landing_row(info: dict[str, Any], label: str = "in_slot") -> list[float]:
    """One toss's :data:`LANDING_FIELDS` from its ``info``, the last column ``info[label]``."""
    released = bool(info["released"])
    on_shelf = released and float(info["d_z"]) >= SHELF_HEIGHT - _FELL_OFF
    return [
        float(released),
        float(on_shelf),
        float(info["landing_s"]),
        float(info["dx_signed"]),
        float(info["dy_signed"]),
        float(bool(info[label])),
    ]


class LandingReplayBuffer(ReplayBuffer):
    """SB3's replay buffer, with every toss's landing kept and sampled with it
    (:class:`LandingSamples`). Any ``Toss-v0`` observation (the paper state too).

    Arguments as :class:`~stable_baselines3.common.buffers.ReplayBuffer`'s, and

    :param label: which success the landing critic learns (:data:`LANDING_LABELS`)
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
        label: str = "in_slot",
    ) -> None:
        if label not in LANDING_LABELS:
            raise UsageError(f"label={label!r}: expected one of {LANDING_LABELS}")
        if optimize_memory_usage:
            raise UsageError("LandingReplayBuffer keeps next observations: no memory optimising")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device,
            n_envs=n_envs,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.label = label
        self.landings = np.zeros((self.buffer_size, self.n_envs, len(LANDING_FIELDS)), np.float32)
        # Allocated by the first toss that brings them (Toss-v0(cell_hits=True)).
        self.cell_hits: np.ndarray | None = None

    def add(
        self,
        obs: np.ndarray,
        next_obs: np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        missing = [k for k in ("released", "landing_s", self.label) if k not in infos[0]]
        if missing:
            raise UsageError(f"LandingReplayBuffer needs Toss-v0's info, missing {missing}")
        self.landings[self.pos] = [landing_row(info, self.label) for info in infos]
        if "cell_hits" in infos[0]:
            if self.cell_hits is None:
                shape = (self.buffer_size, self.n_envs, len(infos[0]["cell_hits"]))
                self.cell_hits = np.full(shape, np.nan, np.float32)
            self.cell_hits[self.pos] = [info["cell_hits"] for info in infos]
        super().add(obs, next_obs, action, reward, done, infos)

    def _get_samples(
        self, batch_inds: np.ndarray, env: VecNormalize | None = None
    ) -> LandingSamples:
        # As SB3's ReplayBuffer, with the env index kept for the landing look-up (NumPy's
        # global generator, as SB3's buffers use).
        env_indices = np.random.randint(0, high=self.n_envs, size=(len(batch_inds),))  # noqa: NPY002
        dones = self.dones[batch_inds, env_indices] * (1 - self.timeouts[batch_inds, env_indices])
        data = (
            self._normalize_obs(self.observations[batch_inds, env_indices, :], env),
            self.actions[batch_inds, env_indices, :],
            self._normalize_obs(self.next_observations[batch_inds, env_indices, :], env),
            dones.reshape(-1, 1),
            self._normalize_reward(self.rewards[batch_inds, env_indices].reshape(-1, 1), env),
        )
        samples = tuple(map(self.to_torch, data))
        hits = self.cell_hits
        return LandingSamples(
            *samples,
            None,
            self.to_torch(self.landings[batch_inds, env_indices]),
            None if hits is None else self.to_torch(hits[batch_inds, env_indices]),
        )
