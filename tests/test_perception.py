"""Perception: camera geometry, every C-pattern from a hand-built scene, agreement with the
grid over random scenes."""

import numpy as np
import pytest

from sb3_toss.envs.perception import (
    Camera,
    Instance,
    Perception,
    RendererSegmenter,
    Segmenter,
)
from sb3_toss.envs.scene import World
from sb3_toss.objects import get_object
from sb3_toss.patterns import ALL_CPATTERNS, classify_slot


@pytest.fixture(scope="module")
def world():
    w = World(get_object("O1"))
    yield w
    w.close()


def hand_built(pattern) -> tuple[np.ndarray, tuple[int, int]]:
    """Corner slot (0, 0) for 2 walls, edge slot (0, 2) for 1, interior (1, 2) for none;
    boxes on the first ``n_movable`` in-grid sides in the order -row, +row, -col, +col;
    every other slot empty."""
    slot = {2: (0, 0), 1: (0, 2), 0: (1, 2)}[pattern.n_walls]
    occ = np.zeros((4, 5), dtype=bool)
    sides = [(slot[0] + dr, slot[1] + dc) for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))]
    inside = [(r, c) for r, c in sides if 0 <= r < 4 and 0 <= c < 5]
    for r, c in inside[: pattern.n_movable]:
        occ[r, c] = True
    return occ, slot


def test_deprojection_of_a_synthetic_plane():
    cam = Camera(eye=(0.5, 0.0, 1.0), target=(0.5, 0.0, 0.0), width=64, height=48)
    depth = np.full((48, 64), 0.7)  # a floor 0.7 m below the camera
    points = cam.deproject(depth)
    assert np.allclose(points[..., 2], 0.3)
    # Image up is world +x, image right is world -y for a camera looking down.
    assert points[0, 32, 0] > points[47, 32, 0]
    assert points[24, 0, 1] > points[24, 63, 1]
    centre = points[23:25, 31:33].reshape(-1, 3).mean(axis=0)
    assert np.allclose(centre[:2], (0.5, 0.0), atol=1e-9)


@pytest.mark.parametrize("pattern", ALL_CPATTERNS, ids=str)
def test_each_cpattern_from_a_hand_built_scene(world, pattern):
    occ, slot = hand_built(pattern)
    assert classify_slot(occ, *slot) == pattern  # the scene is what it claims
    world.reset(occ)
    estimate = Perception(world).perceive()
    assert (estimate.occupancy == occ).all()
    assert estimate.cpattern(slot) == pattern
    for det in estimate.detections:
        assert np.linalg.norm(det.centre - world.grid.slot_center(*det.slot)) < 0.008


def test_perception_agrees_with_the_grid_over_50_random_scenes(world):
    rng = np.random.default_rng(2024)
    perception = Perception(world)
    agree = total = 0
    for _ in range(50):
        occ = rng.random((4, 5)) < rng.uniform(0.2, 0.9)
        world.reset(occ)
        est = perception.perceive()
        agree += int((est.occupancy == occ).sum())
        total += occ.size
        free = ~occ
        if free.any():
            r, c = map(int, np.argwhere(free)[0])
            if (est.occupancy == occ).all():
                assert est.cpattern((r, c)) == classify_slot(occ, r, c)
    assert agree / total >= 0.99


@pytest.mark.slow
@pytest.mark.parametrize("name", ["O2", "U3"])
def test_perception_for_the_smallest_and_largest_box(name):
    w = World(get_object(name))
    try:
        rng = np.random.default_rng(7)
        perception = Perception(w)
        agree = total = 0
        for _ in range(50):
            occ = rng.random((4, 5)) < 0.5
            w.reset(occ)
            agree += int((perception.perceive().occupancy == occ).sum())
            total += occ.size
        assert agree / total >= 0.99
    finally:
        w.close()


def test_a_box_out_of_place_is_seen_where_it_is(world):
    occ = np.zeros((4, 5), dtype=bool)
    occ[2, 3] = True
    placed = world.reset(occ)
    body = placed[(2, 3)]
    x, y = world.grid.slot_center(1, 1)
    world.sim.set_pose(body, (x, y, 0.30 + world.obj.height / 2))
    est = Perception(world).perceive()
    assert est.occupancy[1, 1] and not est.occupancy[2, 3]


class _NothingSegmenter(Segmenter):
    def segment(self, rgb, depth):
        return []


def test_a_custom_segmenter_plugs_in(world):
    occ = np.ones((4, 5), dtype=bool)
    world.reset(occ)
    est = Perception(world, segmenter=_NothingSegmenter()).perceive()
    assert not est.occupancy.any()
    assert len(est.free_slots) == 20


def test_renderer_segmenter_reports_boxes_and_walls(world):
    occ = np.zeros((4, 5), dtype=bool)
    occ[0, 0] = True
    world.reset(occ)
    perception = Perception(world)
    frame = perception.camera.capture()
    assert isinstance(perception.segmenter, RendererSegmenter)
    instances = perception.segmenter.segment(frame.rgb, frame.depth)
    cats = [i.category for i in instances]
    assert cats.count("box") == 1 and cats.count("container") == 4
    assert all(isinstance(i, Instance) and i.mask.any() for i in instances)
