"""The space a toss's motion must keep out of: the shelf, the container and the boxes in it.

The fast toss drives the gripper along its planned path whatever it meets, and the arm
starts a swing by being put at its start angles. A swing whose arm, gripper or held box
passes through the container or the boxes standing in it would then shove them aside or
press them into the shelf. A real arm's planner rejects such a motion before it starts,
and so does :func:`path_is_clear`: from the swing's forward kinematics alone, with no
physics, it asks whether every sampled point of the arm's links (as thick lines between
their joints), of the gripper's extent and, up to the release, of the held box stays out
of the keep-out space, which is

- the shelf, up to its surface;
- the container, walls included, up to the walls' top;
- every slot a box stands in, up to that box's top plus :data:`MARGIN`.

It is conservative: an empty slot counts as solid up to the walls' top, so no toss reaches
down into the container.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from sb3_toss.objects import BoxObject

from .kinematics import GRASP_DEPTH, SwingProfile, joint_origins, swing_frames
from .scene import SHELF_HEIGHT, SHELF_MARGIN, WALL_HEIGHT, WALL_THICKNESS, Grid

#: Clearance kept above a standing box's top (m)
MARGIN = 0.01
#: Points per edge of the lattice that samples the gripper's and the box's extents
LATTICE = 3
#: Radius of the arm's links about the lines between their joints (m): the UR5e's are
#: 45-60 mm, and the lines are the DH frames', a few centimetres off some links' axes
LINK_RADIUS = 0.07
#: Points sampled along each link, ends included
LINK_POINTS = 6
#: The swing is sampled every this many physics steps (the gripper moves at most about
#: 3 m/s: 25 mm between samples)
EVERY = 2
_ALONG = np.linspace(0.0, 1.0, LINK_POINTS)[None, None, :, None]


@functools.lru_cache(maxsize=64)
def lattice(half: tuple[float, float, float], low_z: float | None = None) -> np.ndarray:
    """Points spread over a box of half extents ``half`` centred on the origin, or, with
    ``low_z``, spanning z from ``low_z`` to ``low_z + 2 * half[2]``; shape (LATTICE**3, 3)."""
    axes = [np.linspace(-h, h, LATTICE) for h in half]
    if low_z is not None:
        axes[2] = axes[2] + low_z + half[2]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    points.flags.writeable = False  # cached: shared by every call
    return points


def blocked(
    points: np.ndarray, grid: Grid, occupied: set[tuple[int, int]], box_height: float
) -> np.ndarray:
    """Which of the world ``points`` (shape (..., 3)) lie in the keep-out space."""
    x, y, z = points[..., 0], points[..., 1], points[..., 2]
    (x0, y0), (sx, sy) = grid.inner_min, grid.inner_size
    t, m = WALL_THICKNESS, SHELF_MARGIN
    on_shelf = (x > x0 - t - m) & (x < x0 + sx + t + m) & (y > y0 - t - m) & (y < y0 + sy + t + m)
    out = on_shelf & (z < SHELF_HEIGHT)
    over = (x > x0 - t) & (x < x0 + sx + t) & (y > y0 - t) & (y < y0 + sy + t)
    out |= over & (z < SHELF_HEIGHT + WALL_HEIGHT)
    if occupied:
        px, py = grid.pitch
        rows, cols = np.floor((x - x0) / px), np.floor((y - y0) / py)
        standing = np.zeros((grid.rows, grid.cols), dtype=bool)
        for r, c in occupied:
            standing[r, c] = True
        inside = (rows >= 0) & (rows < grid.rows) & (cols >= 0) & (cols < grid.cols)
        cell = np.zeros_like(inside)
        r_i = rows[inside].astype(int)
        c_i = cols[inside].astype(int)
        cell[inside] = standing[r_i, c_i]
        out |= cell & (z < SHELF_HEIGHT + box_height + MARGIN)
    return out


def path_is_clear(
    profile: SwingProfile,
    dt: float,
    base: tuple[float, float, float],
    yaw: float,
    hand_extent: tuple[float, float, float],
    box_in_grasp: tuple[np.ndarray, np.ndarray],
    obj: BoxObject,
    grid: Grid,
    occupied: set[tuple[int, int]],
) -> bool:
    """Whether the swing, sampled every :data:`EVERY` physics steps of ``dt`` from its start
    to its stop, keeps the arm's
    links, the gripper (``hand_extent``: half widths across the flange's x and y, length
    along its z) and, up to the release, the held box (its pose in the grasp frame, rotation
    matrix) out of the keep-out space."""
    step = EVERY * dt
    times = np.minimum(np.arange(0.0, profile.stop_time + step, step), profile.stop_time)
    q, qd = profile.sample_many(times)
    ceiling = SHELF_HEIGHT + max(WALL_HEIGHT, obj.height + MARGIN if occupied else 0.0)
    (x0, y0), (sx, sy) = grid.inner_min, grid.inner_size
    reach = WALL_THICKNESS + SHELF_MARGIN
    low, high = np.array([x0 - reach, y0 - reach]), np.array([x0 + sx + reach, y0 + sy + reach])

    def near(centres: np.ndarray, radius: float) -> np.ndarray:
        """Which spheres of ``radius`` about ``centres`` (..., 3) may reach the keep-out
        space: the cheap test that spares the full one almost everywhere."""
        xy = centres[..., :2]
        return (
            (centres[..., 2] - radius < ceiling)
            & np.all(xy > low - radius, axis=-1)
            & np.all(xy < high + radius, axis=-1)
        )

    # The links, as spheres along the lines between their joints.
    joints = joint_origins(q, base, yaw)  # shoulder to flange
    links = (joints[:, :-1, None] + _ALONG * (joints[:, 1:, None] - joints[:, :-1, None])).reshape(
        -1, 3
    )
    close = links[near(links, LINK_RADIUS)]
    if len(close):
        r = LINK_RADIUS
        offsets = np.array([[0, 0, 0], [0, 0, -r], [r, 0, 0], [-r, 0, 0], [0, r, 0], [0, -r, 0]])
        if blocked(close[:, None, :] + offsets, grid, occupied, obj.height).any():
            return False
    # The gripper and the held box, as lattices in the flange frame.
    hx, hy, hz = hand_extent
    hand = lattice((float(hx), float(hy), float(hz) / 2), low_z=0.0)
    rel_pos, rel_rot = box_in_grasp
    box = lattice(tuple(float(h) for h in obj.half_extents)) @ np.asarray(rel_rot).T + rel_pos
    box[:, 2] += GRASP_DEPTH
    n_held = min(len(times), math.ceil(profile.release_time / step) + 1)
    pos, rot, *_ = swing_frames(q, qd, base, yaw)
    for local, n in ((hand, len(times)), (box, n_held)):
        centre = local.mean(axis=0)
        radius = float(np.linalg.norm(local - centre, axis=1).max())
        rows = np.flatnonzero(near(pos[:n] + rot[:n] @ centre, radius))
        if len(rows):
            points = np.matmul(rot[rows], local.T).transpose(0, 2, 1) + pos[rows, None, :]
            if blocked(points, grid, occupied, obj.height).any():
                return False
    return True
