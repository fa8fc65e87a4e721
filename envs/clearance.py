"""Which neighbouring boxes a toss would have met: the box's path against boxes standing in
the eight cells around its target.

A toss in an empty container also says what it would have done among boxes: wherever its
path stays clear of a cell, a box standing there would not have changed it. For each of the
target's eight cells (:data:`CELLS`, the observation's neighbourhood) :func:`cell_depths`
gives how deep the tossed box's path reaches into a box standing upright at the cell's
centre, once in flight and once on the shelf. These are ``Toss-v0``'s ``info["cell_hits"]``,
from which the crowd ranker's touch head learns (``crowd={"touch": True}``). A path measured
among boxes that it met is what happened, not what an empty container would have seen.
"""

from __future__ import annotations

import numpy as np

from sb3_toss.objects import BoxObject

from .scene import SHELF_HEIGHT, Grid

#: The eight cells around the target, as (row, column) offsets, in the order of the
#: observation's neighbourhood (``sb3_toss.envs.toss_env.NEIGHBOURHOOD`` is this)
CELLS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))
#: A box whose lowest point is this far above the shelf or less is on the shelf (sliding,
#: tipping, bouncing low) rather than in flight
ON_SHELF = 0.01
#: Depths are exact down to this far apart (m); a path that stays further from a cell gets a
#: lower bound of its distance (the gap between the two boxes' bounding spheres)
EXACT_WITHIN = 0.05
#: Cell depths of a cell outside the grid
OUTSIDE = float("nan")


def rotations(quaternions: np.ndarray) -> np.ndarray:
    """Rotation matrices (n, 3, 3) of quaternions (n, 4) in PyBullet's (x, y, z, w) order:
    ``Sim.rotation`` for all of a path at once (one call per pose took 3.5 times as long)."""
    x, y, z, w = np.moveaxis(np.asarray(quaternions, dtype=float), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def box_depth(
    pos: np.ndarray, rot: np.ndarray, half: np.ndarray, centres: np.ndarray
) -> np.ndarray:
    """How far boxes of half extents ``half`` at ``pos`` (n, 3) with rotations ``rot``
    (n, 3, 3) reach into upright, unrotated boxes of the same size at ``centres`` (n, 3), pair
    by pair: the least overlap over the 15 separating axes (n,). Positive: they overlap by
    that much along the axis that separates them most cheaply; negative: a separating axis
    keeps them at least that far apart."""
    half = np.asarray(half, dtype=float)
    a = np.swapaxes(rot, 1, 2)  # a[t, i]: the moving box's i-th axis
    eye = np.broadcast_to(np.eye(3), a.shape)
    # Cross products of the moving box's axes with the fixed box's; a cross product of
    # parallel axes is no axis, and a face axis stands in for it.
    cross = np.cross(a[:, :, None, :], eye[:, None, :, :]).reshape(-1, 9, 3)
    norm = np.linalg.norm(cross, axis=2, keepdims=True)
    cross = np.where(norm > 1e-9, cross / np.maximum(norm, 1e-12), np.repeat(a, 3, axis=1))
    axes = np.concatenate([a, eye, cross], axis=1)  # (n, 15, 3)
    reach = np.abs(axes @ rot) @ half + np.abs(axes) @ half
    offset = np.abs(axes @ (centres - pos)[:, :, None])[:, :, 0]
    return (reach - offset).min(axis=1)


def cell_depths(
    positions: np.ndarray,
    quaternions: np.ndarray,
    obj: BoxObject,
    grid: Grid,
    slot: tuple[int, int],
) -> np.ndarray:
    """The deepest reach of a box's path (poses after release, shape (n, 3) and (n, 4)) into
    a box standing in each of the target's eight :data:`CELLS`: shape (2, 8), in flight
    (row 0) and on the shelf (row 1), in metres; -inf where the path has no pose of that
    kind, :data:`OUTSIDE` for a cell outside the grid. Negative depths are distances apart,
    exact down to :data:`EXACT_WITHIN`."""
    out = np.full((2, len(CELLS)), -np.inf)
    inside = [0 <= slot[0] + dr < grid.rows and 0 <= slot[1] + dc < grid.cols for dr, dc in CELLS]
    out[:, ~np.asarray(inside)] = OUTSIDE
    pos = np.asarray(positions, dtype=float).reshape(-1, 3)
    if not len(pos) or not any(inside):
        return out
    half = np.asarray(obj.half_extents, dtype=float)
    rot = rotations(np.asarray(quaternions).reshape(-1, 4))
    cells = [k for k, ok in enumerate(inside) if ok]
    centres = np.array(
        [
            (*grid.slot_center(slot[0] + CELLS[k][0], slot[1] + CELLS[k][1]), SHELF_HEIGHT)
            for k in cells
        ]
    )
    centres[:, 2] += obj.height / 2
    # Boxes whose bounding spheres are EXACT_WITHIN apart are at least that far apart: only
    # the pairs nearer than that need the separating axes.
    gap = np.linalg.norm(centres[None] - pos[:, None], axis=2) - 2 * np.linalg.norm(half)
    depth = -gap
    close = np.nonzero(gap < EXACT_WITHIN)
    if len(close[0]):
        depth[close] = box_depth(pos[close[0]], rot[close[0]], half, centres[close[1]])
    low = pos[:, 2] - np.abs(rot[:, 2, :]) @ half
    for row, poses in enumerate((low >= SHELF_HEIGHT + ON_SHELF, low < SHELF_HEIGHT + ON_SHELF)):
        if poses.any():
            out[row, cells] = depth[poses].max(axis=0)
    return out


def path_depths(
    path: list[tuple[tuple, tuple]], obj: BoxObject, grid: Grid, slot: tuple[int, int]
) -> np.ndarray:
    """:func:`cell_depths` of a path as ``execute_toss(path=...)`` records it ((position,
    quaternion) pairs), flattened to 16 float32 values (flight, then shelf)."""
    positions = np.array([p for p, _ in path]).reshape(-1, 3)
    quaternions = np.array([q for _, q in path]).reshape(-1, 4)
    return cell_depths(positions, quaternions, obj, grid, slot).reshape(-1).astype(np.float32)
