"""The box's path against boxes standing around its slot (``sb3_toss.envs.clearance``)."""

import math

import gymnasium as gym
import numpy as np
import pytest

import sb3_toss  # noqa: F401  (registers Toss-v0)
from sb3_toss.envs.clearance import CELLS, ON_SHELF, box_depth, cell_depths, rotations
from sb3_toss.envs.scene import SHELF_HEIGHT, Grid
from sb3_toss.envs.toss_env import NEIGHBOURHOOD
from sb3_toss.errors import UsageError
from sb3_toss.objects import get_object


def yaw(angle: float) -> np.ndarray:
    """PyBullet's quaternion (x, y, z, w) of a turn by ``angle`` about z."""
    return np.array([0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2)])


def test_rotations_match_pybullet():
    from sb3_toss.envs.sim import Sim

    q = np.array([[0.1, -0.3, 0.5, 0.8], [0.0, 0.0, 0.0, 1.0]])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for quat, rot in zip(q, rotations(q), strict=True):
        np.testing.assert_allclose(rot, Sim.rotation(quat), atol=1e-12)


def test_cells_are_the_observations_neighbourhood():
    assert CELLS == NEIGHBOURHOOD


@pytest.mark.parametrize(
    "dx, expected",
    [
        (0.0, 0.04),  # on top of each other: the thinnest side twice (2 x 0.02)
        (0.03, 0.04),  # along the long side 2 x 0.05 - 0.03 = 0.07: the short side binds
        (0.09, 0.01),  # 2 x 0.05 - 0.09
        (0.11, -0.01),  # a centimetre apart
    ],
)
def test_box_depth_of_aligned_boxes(dx, expected):
    half = np.array([0.05, 0.02, 0.10])
    depth = box_depth(np.array([[dx, 0.0, 0.0]]), rotations(yaw(0.0)[None]), half, np.zeros((1, 3)))
    assert depth[0] == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("gap", [-0.001, 0.001])
def test_box_depth_of_a_box_turned_by_45_degrees(gap):
    """A square box turned by 45 deg reaches h * sqrt(2) along x: it meets an unturned one
    whose near face is at dx - h exactly when dx < h (1 + sqrt 2)."""
    h = 0.03
    half = np.array([h, h, 0.1])
    dx = h * (1 + math.sqrt(2)) + gap
    depth = box_depth(
        np.array([[0.0, 0.0, 0.0]]), rotations(yaw(math.pi / 4)[None]), half, np.array([[dx, 0, 0]])
    )
    assert depth[0] == pytest.approx(-gap, abs=1e-12)


def test_cell_depths_in_flight_and_on_the_shelf():
    """A box that flies over the cell nearer the arm 4 cm above its neighbour's top, then
    slides 2 cm into the cell beyond the slot; the slot at the grid's near edge has no cells
    before it."""
    obj = get_object("O1")
    grid = Grid(obj)
    rest_z = SHELF_HEIGHT + obj.height / 2
    slot = (1, 2)
    near, far = grid.slot_center(0, 2), grid.slot_center(2, 2)
    centre = grid.slot_center(*slot)
    positions = np.array(
        [
            (*near, rest_z + obj.height + 0.04),  # high over the near cell
            (*centre, rest_z + 0.002),  # landed in the slot (within ON_SHELF)
            (*(far - (obj.width - 0.02, 0.0)), rest_z),  # 2 cm into the far cell's box
        ]
    )
    quats = np.tile(yaw(0.0), (3, 1))
    depths = cell_depths(positions, quats, obj, grid, slot)
    assert depths.shape == (2, 8)
    k_near, k_far = CELLS.index((-1, 0)), CELLS.index((1, 0))
    assert depths[0, k_near] == pytest.approx(-0.04, abs=1e-9)  # 4 cm clear of its top
    assert depths[1, k_far] == pytest.approx(0.02, abs=1e-9)
    # The landing in the slot keeps the slot's clearance from the side cells.
    k_side = CELLS.index((0, 1))
    assert depths[1, k_side] == pytest.approx(-(grid.pitch[1] - obj.depth), abs=1e-9)
    assert ON_SHELF > 0.002
    edge = cell_depths(positions, quats, obj, grid, (0, 0))
    outside = [k for k, (dr, dc) in enumerate(CELLS) if dr < 0 or dc < 0]
    assert np.isnan(edge[:, outside]).all()
    assert not np.isnan(np.delete(edge, outside, axis=1)).any()
    # No pose of a kind: nothing reached.
    assert (cell_depths(positions[:1], quats[:1], obj, grid, slot)[1] == -np.inf).all()


def test_toss_env_reports_cell_hits_when_asked():
    env = gym.make("sb3_toss/Toss-v0", neighbours=False, cell_hits=True)
    env.reset(seed=0, options={"slot": (0, 0)})
    env.action_space.seed(0)
    _, _, _, _, info = env.step(env.action_space.sample())
    hits = info["cell_hits"]
    assert hits.shape == (16,) and hits.dtype == np.float32
    outside = np.array([dr < 0 or dc < 0 for dr, dc in CELLS] * 2)
    assert np.isnan(hits[outside]).all() and not np.isnan(hits[~outside]).any()
    env.close()
    plain = gym.make("sb3_toss/Toss-v0")
    plain.reset(seed=0)
    assert "cell_hits" not in plain.step(plain.action_space.sample())[4]
    plain.close()
    with pytest.raises(UsageError, match="cell_hits=1 must be true or false"):
        gym.make("sb3_toss/Toss-v0", cell_hits=1)
