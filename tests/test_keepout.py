"""The keep-out space: no swing brings the arm, the gripper or the held box into the
container or onto the boxes in it."""

import numpy as np
import pytest

from sb3_toss.envs import keepout, playbook
from sb3_toss.envs import kinematics as K
from sb3_toss.envs.robot import HAND_EXTENT, swing
from sb3_toss.envs.scene import SHELF_HEIGHT, WALL_HEIGHT, WALL_THICKNESS, Grid
from sb3_toss.envs.toss import (
    PATH_BLOCKED,
    box_in_grasp,
    execute_toss,
    lowest_point,
    watched_toss,
)
from sb3_toss.envs.toss_env import ACTION_NVEC, ACTION_RANGES_DEG, TossEnv, action_to_angles
from sb3_toss.objects import get_object

O1 = get_object("O1")
GRID = tuple(ACTION_RANGES_DEG)


def test_joint_origins_end_at_the_flange_of_forward_kinematics():
    rng = np.random.default_rng(0)
    q = rng.uniform(-3.0, 3.0, (5, 6))
    base, yaw = (0.1, -0.2, 0.4), np.pi
    world = K.dh_transform(yaw, 0.0, 0.0, 0.0)
    world[:3, 3] = base
    origins = K.joint_origins(q, base, yaw)
    assert origins.shape == (5, 6, 3)
    for i in range(5):
        np.testing.assert_allclose(origins[i, 5], (world @ K.forward_kinematics(q[i]))[:3, 3])
        # The shoulder stands d1 above the base, whatever the joints.
        np.testing.assert_allclose(origins[i, 0], np.add(base, (0.0, 0.0, K.DH_D[0])))


def test_keep_out_space_at_its_edges():
    grid = Grid(O1)
    (x0, y0), (sx, _) = grid.inner_min, grid.inner_size
    centre = grid.slot_center(1, 2)
    wall_top = SHELF_HEIGHT + WALL_HEIGHT
    box_top = SHELF_HEIGHT + O1.height + keepout.MARGIN

    def hit(x, y, z, occupied=frozenset()):
        return bool(keepout.blocked(np.array([x, y, z]), grid, set(occupied), O1.height))

    # Over an empty slot: solid up to the walls' top, free above.
    assert hit(*centre, wall_top - 0.001) and not hit(*centre, wall_top + 0.001)
    # Over a slot with a box standing in it: solid up to the box's top plus the margin.
    assert hit(*centre, box_top - 0.001, {(1, 2)}) and not hit(*centre, box_top + 0.001, {(1, 2)})
    # The slot beside it keeps the walls' height.
    beside = grid.slot_center(1, 3)
    assert not hit(*beside, wall_top + 0.001, {(1, 2)})
    # Just outside the near wall: the shelf, up to its surface only.
    x = x0 - WALL_THICKNESS - 0.005
    assert hit(x, y0 + 0.1, SHELF_HEIGHT - 0.001) and not hit(x, y0 + 0.1, SHELF_HEIGHT + 0.001)
    # Beyond the shelf's margin there is nothing.
    assert not hit(x0 - WALL_THICKNESS - 0.11, y0 + 0.1, SHELF_HEIGHT - 0.1)
    assert not hit(x0 + sx + WALL_THICKNESS + 0.11, 0.0, 0.0)


def _path_clear(env, action, ranges, occupied):
    world, arm = env.world, env.world.arm
    slot, _, grasp = env.task
    q1 = arm.aim(world.grid.slot_center(*slot))
    start, release = action_to_angles(action, ranges_deg=ranges)
    profile = swing(arm.configuration(q1, start), arm.configuration(q1, release))
    pos, orn = box_in_grasp(world.obj, grasp, world.sim)
    return keepout.path_is_clear(
        profile,
        world.sim.timestep,
        tuple(arm.base),
        arm.yaw,
        HAND_EXTENT,
        (pos, world.sim.rotation(orn)),
        world.obj,
        world.grid,
        occupied,
    )


def _random_tosses(arm: str, n: int, seed: int):
    """``n`` random tosses among boxes: for each, the outcome, whether the
    arm touched the container or a box in it, and the lowest neighbour's lowest point."""
    env = TossEnv(**playbook.scene_kwargs({"object_name": "O1", "arm": arm}, 2))
    world, sim = env.world, env.world.sim
    rng = np.random.default_rng(seed)
    results = []
    try:
        for i in range(n):
            env.reset(seed=seed * 1000 + i)
            slot, occupancy, grasp = env.task
            neighbours = world.reset(occupancy)
            action = rng.integers(0, ACTION_NVEC)
            out, touched = watched_toss(
                world, slot, grasp, *action_to_angles(action, GRID), neighbours
            )
            lowest = min(
                (lowest_point(sim, O1, *sim.pose(b)) for b in neighbours.values()),
                default=SHELF_HEIGHT,
            )
            results.append((out, touched, lowest))
    finally:
        env.close()
    return results


@pytest.mark.parametrize("arm", ["hand", pytest.param("full", marks=pytest.mark.slow)])
def test_no_random_swing_meets_the_container(arm):
    # Without the keep-out check about one random toss in ten on this grid brought the arm
    # onto the boxes or the shelf, and some pressed boxes into the shelf by centimetres.
    results = _random_tosses(arm, 150, seed=3)
    refused = [out for out, _, _ in results if out.failure == PATH_BLOCKED]
    assert 0 < len(refused) < len(results) / 2
    assert not any(touched for _, touched, _ in results)
    assert min(low for _, _, low in results) > SHELF_HEIGHT - 0.005
    for out in refused:
        assert not out.released and not out.success and not out.in_slot
        assert out.neighbour_push == 0.0 and out.extra["flight_time"] == 0.0


def test_a_refused_swing_moves_nothing():
    env = TossEnv(**playbook.scene_kwargs({"object_name": "O1"}, 2))
    world, sim = env.world, env.world.sim
    rng = np.random.default_rng(0)
    try:
        for i in range(200):
            env.reset(seed=i)
            slot, occupancy, grasp = env.task
            neighbours = world.reset(occupancy)
            action = rng.integers(0, ACTION_NVEC)
            if not _path_clear(env, action, GRID, set(neighbours)):
                break
        else:
            pytest.fail("no refused swing in 200 random ones")
        before = {b: sim.pose(b)[0] for b in [*neighbours.values(), world.held_box]}
        steps = sim.time
        out = execute_toss(world, slot, grasp, *action_to_angles(action, GRID), neighbours)
        assert out.failure == PATH_BLOCKED and not out.released
        assert sim.time == steps  # not a physics step
        for body, pos in before.items():
            np.testing.assert_array_equal(sim.pose(body)[0], pos)
    finally:
        env.close()
