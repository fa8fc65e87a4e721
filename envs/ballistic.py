"""Where a toss would land without air, bounce or slide: a physics prior for the critic.

An action fixes the swing completely (:data:`~sb3_toss.envs.toss_env.ACTION_RANGES_DEG`
and the time law of :class:`~sb3_toss.envs.kinematics.SwingProfile`), so the grasp point's
position and velocity as the gripper opens follow from the forward kinematics alone, and
from them the ballistic flight to the shelf's height. All of it lies in the swing plane,
whatever slot joint 1 aims at, so it is a function of the action alone.

The features (:func:`toss_features`, or :class:`TossFeatures` on bins inside a network) are
what a critic can build its value on, learning only what the ballistic flight leaves out: the
grasp's offset, the bounce and the slide (TossingBot's residual physics, Zeng et al. 2019).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
import torch as th
from torch import nn

from sb3_toss.errors import UsageError

from .kinematics import GRASP_DEPTH, MAX_JOINT_ACCELERATION, MAX_JOINT_SPEED, swing_frames
from .robot import Robot
from .scene import ARM_BASE_XY, PEDESTAL_HEIGHT, SHELF_HEIGHT

GRAVITY = 9.81
#: Largest pool of AimedStarts (a model's settings must not ask for unbounded memory)
MAX_POOL = 1 << 20
#: d(tilt)/d(q2 + q3 + q4): the joints' angles add up to the tool's pitch in the plane
#: (checked against the kinematics in the tests)
SPIN_SIGN = -1.0
#: Height above the shelf at which the grasp point's flight is cut (a box held near its
#: middle lands with its grasp point about this high)
LANDING_HEIGHT = SHELF_HEIGHT + 0.05
#: Feature names, in column order
FEATURES = (
    "land_s",  # ballistic landing distance along the swing plane (m)
    "flight_time",  # release to the landing height (s)
    "release_s",  # release point along the plane (m)
    "release_z",  # release height above the landing height (m)
    "speed_s",  # release velocity along the plane (m/s)
    "speed_z",  # release velocity upwards (m/s)
    "spin",  # the tool's angular speed about the swing axis at release (rad/s)
    "tilt",  # the tool's angle from pointing down at release, in the swing plane (rad)
    "land_tilt",  # that angle at the landing, turned on at the release spin (rad)
    "impact_speed_z",  # vertical speed at the landing height (m/s, negative downwards)
)
# Centre and half-range of every feature over the first, narrower action grid (rounded), so
# that the network sees values of about [-1, 1] for tosses towards the container: fixed
# numbers, not fitted to data. Today's wider grid keeps them (its tosses backwards and its
# lobs reach a few units), so that the tosses that matter are coded as finely as before.
_CENTRE = np.array([0.6, 0.35, 0.35, 0.25, 1.0, 0.5, 0.0, 0.0, 0.0, -3.0])
_SCALE = np.array([0.6, 0.25, 0.25, 0.25, 1.5, 1.5, 6.0, 1.0, 1.5, 1.0])


def _angle_grid(ranges_deg: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joint angles of bin 0 and the step per bin (rad), factor by factor, from the env's own
    bins-to-angles map (over ``ranges_deg``, default the env's)."""
    from .toss_env import action_to_angles

    zero, one = np.zeros(6, np.int64), np.ones(6, np.int64)
    lo = np.concatenate(action_to_angles(zero, ranges_deg))
    return lo, np.concatenate(action_to_angles(one, ranges_deg)) - lo


@functools.lru_cache(maxsize=2)
def release_table(ranges_deg: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For every combination of release bins (joints 2-4, row-major): the grasp point's
    (s, z) in the swing plane, its Jacobian d(s, z)/d(q2, q3, q4), and the tool's signed tilt
    in the swing plane (towards the toss positive; it turns with q2 + q3 + q4 one to one)."""
    from .toss_env import ACTION_NVEC

    grids = np.meshgrid(*(np.arange(n) for n in ACTION_NVEC[3:]), indexing="ij")
    release_bins = np.stack([g.reshape(-1) for g in grids], axis=1)
    lo, step = _angle_grid(ranges_deg)
    q234 = lo[3:] + step[3:] * release_bins
    q1 = 0.0
    direction = Robot(None, (*ARM_BASE_XY, PEDESTAL_HEIGHT), math.pi).toss_direction(q1)
    q5, q6 = Robot.wrist(q1)
    n = len(q234)
    q = np.column_stack([np.full(n, q1), q234, np.full(n, q5), np.full(n, q6)])
    base = (*ARM_BASE_XY, PEDESTAL_HEIGHT)
    pos, rot, _, _, _ = swing_frames(q, np.zeros_like(q), base, math.pi)
    tool_z = rot[:, :, 2]
    grasp = pos + GRASP_DEPTH * tool_z
    s = (grasp[:, :2] - np.asarray(ARM_BASE_XY)) @ direction
    jac = np.zeros((n, 2, 3))
    for j in range(3):
        qd = np.zeros_like(q)
        qd[:, 1 + j] = 1.0
        _, _, lin, ang, _ = swing_frames(q, qd, base, math.pi)
        vel = lin + np.cross(ang, GRASP_DEPTH * tool_z)
        jac[:, 0, j] = vel[:, :2] @ direction
        jac[:, 1, j] = vel[:, 2]
    tilt = np.arctan2(tool_z[:, :2] @ direction, -tool_z[:, 2])
    return np.column_stack([s, grasp[:, 2]]), jac, tilt


def toss_features(bins: np.ndarray, ranges_deg: tuple | None = None) -> np.ndarray:
    """The ballistic features (:data:`FEATURES`, unscaled) of actions, shape (N, 6) -> (N, 10),
    on the env's action grid or the grid over ``ranges_deg``."""
    module = TossFeatures(scaled=False, ranges_deg=ranges_deg)
    return module(th.as_tensor(np.asarray(bins))).numpy()


class TossFeatures(nn.Module):
    """:data:`FEATURES` of ``Toss-v0`` actions (0-based bins, any leading shape, last axis
    the six factors), scaled to about [-1, 1] unless ``scaled=False``. No parameters: the
    tables are buffers rebuilt from the kinematics, not saved. ``ranges_deg``: another action
    grid's ranges (comparisons of grids; a model always uses the env's)."""

    def __init__(self, scaled: bool = True, ranges_deg: tuple | None = None) -> None:
        super().__init__()
        from .toss_env import ACTION_NVEC

        if ranges_deg is not None:
            ranges_deg = tuple((float(lo), float(hi)) for lo, hi in ranges_deg)
        position, jac, tilt = release_table(ranges_deg)
        self.register_buffer("position", th.as_tensor(position, dtype=th.float32), False)
        self.register_buffer("jac", th.as_tensor(jac, dtype=th.float32), False)
        self.register_buffer("tilt", th.as_tensor(tilt, dtype=th.float32), False)
        lo, step = _angle_grid(ranges_deg)
        self.register_buffer("lo", th.as_tensor(lo, dtype=th.float32), False)
        self.register_buffer("step", th.as_tensor(step, dtype=th.float32), False)
        strides = np.array([ACTION_NVEC[4] * ACTION_NVEC[5], ACTION_NVEC[5], 1])
        self.register_buffer("strides", th.as_tensor(strides, dtype=th.int64), False)
        self.register_buffer("centre", th.as_tensor(_CENTRE, dtype=th.float32), False)
        self.register_buffer("scale", th.as_tensor(_SCALE, dtype=th.float32), False)
        self.scaled = scaled

    def forward(self, bins: th.Tensor) -> th.Tensor:
        bins = bins.long()
        angles = self.lo + self.step * bins.to(self.lo.dtype)
        delta = angles[..., 3:] - angles[..., :3]
        # The time law: every joint moves in proportion to its share of the largest span,
        # and the path passes the release angles at the lower of the speed and the
        # acceleration limits (SwingProfile.path_speed).
        span = delta.abs().max(dim=-1, keepdim=True).values.clamp(min=1e-6)
        path_speed = th.minimum(
            MAX_JOINT_SPEED / span, th.sqrt(2.0 * MAX_JOINT_ACCELERATION / span)
        )
        qd = delta * path_speed
        row = (bins[..., 3:] * self.strides).sum(dim=-1)
        position = self.position[row]
        velocity = (self.jac[row] @ qd.unsqueeze(-1)).squeeze(-1)
        s, z = position[..., 0], position[..., 1] - LANDING_HEIGHT
        vs, vz = velocity[..., 0], velocity[..., 1]
        # z + vz t - g t^2 / 2 = 0, the later root; a release below the landing height
        # lands at once.
        t = (vz + th.sqrt((vz * vz + 2.0 * GRAVITY * z).clamp(min=0.0))) / GRAVITY
        t = t.clamp(min=0.0)
        spin = qd.sum(dim=-1)
        tilt = self.tilt[row]
        columns = [
            s + vs * t,
            t,
            s,
            z,
            vs,
            vz,
            spin,
            tilt,
            tilt + SPIN_SIGN * spin * t,
            vz - GRAVITY * t,
        ]
        out = th.stack(columns, dim=-1).to(th.float32)
        return (out - self.centre) / self.scale if self.scaled else out

    def landing_prior(self, features: th.Tensor) -> th.Tensor:
        """The ballistic landing along the plane (m) from this module's output: what a
        landing critic predicts the rest position beyond (residual physics)."""
        land = features[..., 0]
        return land * self.scale[0] + self.centre[0] if self.scaled else land


class AimedStarts(nn.Module):
    """Search starts for the critic aimed at the observed target: from a fixed pool of random
    actions, those whose ballistic landing lies within ``window`` of the target along the
    swing plane and whose tool arrives within ``tilt`` of upright (``benchmarks/
    landing_by_row.py``: a box that arrives tilted never stays in its slot), in a fixed random
    order; the best-aimed of the rest fill up when too few qualify.

    :param grid: the container's inner corner and extent ``[x0, y0, sx, sy]`` (m), to read the
        target from the last two observation entries as ``Toss-v0`` codes it
    :param target: a fixed target distance along the swing plane instead (paper state)
    :param pool: random actions to choose from
    :param window: ballistic aim window (m)
    :param tilt: largest tool tilt at landing (rad)
    """

    def __init__(
        self,
        grid: list[float] | None = None,
        target: float | None = None,
        pool: int = 65536,
        window: float = 0.10,
        tilt: float = 0.8,
    ) -> None:
        super().__init__()
        from .robot import SWING_PLANE_OFFSET
        from .toss_env import ACTION_NVEC

        if (grid is None) == (target is None):
            raise UsageError("AimedStarts needs grid=[x0, y0, sx, sy] or target=<distance>")
        if grid is not None and len(grid) != 4:
            raise UsageError(f"grid={grid}: expected [x0, y0, sx, sy]")
        if not 1 <= int(pool) <= MAX_POOL:
            raise UsageError(f"pool={pool}: expected 1 to {MAX_POOL} actions")
        if not (float(window) > 0.0 and float(tilt) > 0.0):
            raise UsageError(f"window={window}, tilt={tilt}: both must be positive")
        gen = th.Generator().manual_seed(2)
        actions = th.stack([th.randint(n, (int(pool),), generator=gen) for n in ACTION_NVEC], 1)
        raw = TossFeatures(scaled=False)(actions)
        self.register_buffer("actions", actions, False)
        self.register_buffer("land", raw[:, FEATURES.index("land_s")], False)
        upright = raw[:, FEATURES.index("land_tilt")].abs() < float(tilt)
        # Fixed random order within the window; outside it, by how far off the aim is.
        order = th.rand(int(pool), generator=gen)
        self.register_buffer("penalty", (~upright).float() * 100.0 + order, False)
        self.window = float(window)
        self.grid = [float(v) for v in grid] if grid is not None else None
        self.target = float(target) if target is not None else None
        self.offset = SWING_PLANE_OFFSET
        self.base = ARM_BASE_XY

    def target_distance(self, obs: th.Tensor) -> th.Tensor:
        """The target's distance along its swing plane for each observation, shape (batch,)."""
        if self.grid is None:
            return obs.new_full((obs.shape[0],), self.target)
        x0, y0, sx, sy = self.grid
        x = (obs[:, -2] + 1.0) / 2.0 * sx + x0 - self.base[0]
        y = (obs[:, -1] + 1.0) / 2.0 * sy + y0 - self.base[1]
        return th.sqrt((x * x + y * y - self.offset**2).clamp(min=0.0))

    def forward(self, obs: th.Tensor, k: int) -> th.Tensor:
        """``k`` aimed starts per observation: 0-based bins, shape (batch, k, 6)."""
        miss = (self.land.unsqueeze(0) - self.target_distance(obs).unsqueeze(1)).abs()
        score = self.penalty + th.where(miss < self.window, 0.0, 10.0 + miss)
        chosen = score.topk(min(k, score.shape[1]), dim=1, largest=False).indices
        return self.actions[chosen]


def aimed_pool(
    distance: float,
    seed: int,
    pool: int = 1 << 18,
    window: float = 0.02,
    tilt: float = math.radians(30.0),
    ranges_deg: tuple | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The actions of a seeded random ``pool`` whose flight ends on a target ``distance``
    (m) along the swing plane: released above the landing height and moving forward,
    landing within ``window`` of it and arriving within ``tilt`` of upright; with the angle
    of each one's arrival below the horizontal (degrees). ``ranges_deg``: another action
    grid's (comparisons of grids).

    :return: 0-based bins (m, 6) in the pool's order, and their descent angles (m,)
    """
    from .toss_env import ACTION_NVEC

    rng = np.random.default_rng(seed)
    bins = np.stack([rng.integers(0, k, int(pool)) for k in ACTION_NVEC], axis=1)
    raw = toss_features(bins, ranges_deg)
    col = {name: raw[:, i] for i, name in enumerate(FEATURES)}
    aimed = (
        (np.abs(col["land_s"] - distance) < window)
        & (np.abs(col["land_tilt"]) < tilt)
        & (col["speed_s"] > 0.0)
        & (col["release_z"] > 0.0)
    )
    descent = np.degrees(np.arctan2(-col["impact_speed_z"][aimed], col["speed_s"][aimed]))
    return bins[aimed], descent


def steep_lobs(
    distance: float,
    n: int,
    seed: int,
    clear: Callable[[np.ndarray], bool] | None = None,
    **kwargs,
) -> np.ndarray:
    """The ``n`` actions of :func:`aimed_pool` (``kwargs``: its settings) that drop most
    steeply onto ``distance``, steepest first; with ``clear``, only actions it accepts (the
    keep-out check of a slot's swings, which refuses many of the steepest). Between boxes a
    steep drop lands where a flat toss meets a neighbour (``benchmarks/steep_lobs.py``).

    :return: 0-based bins, shape (at most ``n``, 6)
    """
    bins, descent = aimed_pool(distance, seed, **kwargs)
    order = bins[np.argsort(-descent, kind="stable")]
    if clear is None:
        return order[:n]
    kept = []
    for action in order:
        if len(kept) == n:
            break
        if clear(action):
            kept.append(action)
    return np.array(kept, dtype=order.dtype).reshape(-1, bins.shape[1])


def aimed_starts_spec(obj, paper_state: bool = False, **kwargs) -> dict:
    """``search_starts`` for a critic on ``Toss-v0`` with box ``obj``: the grid that codes
    the target in the observation, or the paper state's fixed slot's distance.

    :param obj: the :class:`~sb3_toss.objects.BoxObject` the env tosses
    :param paper_state: the 4-value observation with its one fixed slot
    :param kwargs: further :class:`AimedStarts` arguments (``pool``, ``window``, ``tilt``)
    """
    from .robot import plane_distance
    from .scene import Grid
    from .toss_env import PAPER_SLOT

    grid = Grid(obj)
    if paper_state:
        target = plane_distance(grid.slot_center(*PAPER_SLOT), ARM_BASE_XY)
        return {"name": "toss-aimed", "target": float(target), **kwargs}
    (x0, y0), (sx, sy) = grid.inner_min, grid.inner_size
    return {"name": "toss-aimed", "grid": [float(x0), float(y0), float(sx), float(sy)], **kwargs}
