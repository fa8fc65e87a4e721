"""Pick-and-place in physics: inverse kinematics, accuracy in a free slot, time against PT."""

import math

import numpy as np
import pytest

from sb3_toss.envs.place import execute_place, grasp_forward, solve_ik
from sb3_toss.envs.robot import GraspState
from sb3_toss.envs.scene import SHELF_HEIGHT, World
from sb3_toss.envs.toss import execute_toss
from sb3_toss.envs.toss_env import action_to_angles
from sb3_toss.objects import get_object


@pytest.fixture(scope="module")
def world():
    w = World(get_object("O1"))
    yield w
    w.close()


def test_ik_reaches_a_tool_down_pose(world):
    arm = world.arm
    goal_p = np.array([0.5, 0.05, 0.62])
    goal_r = np.diag([-1.0, 1.0, -1.0])  # tool down, fingers along world y
    seed = arm.configuration(arm.aim(goal_p[:2]), np.array([-2.2, 1.6, -1.0]))
    q = solve_ik(seed, goal_p, goal_r, arm.base, arm.yaw)
    p, r = grasp_forward(q, arm.base, arm.yaw)
    assert np.linalg.norm(p - goal_p) < 1e-5
    assert np.allclose(r, goal_r, atol=1e-5)
    # The physics engine's own forward kinematics agrees.
    arm.reset(q)
    sim_p, sim_o = arm.grasp_pose()
    assert np.linalg.norm(sim_p - goal_p) < 1e-4
    assert np.allclose(world.sim.rotation(sim_o), goal_r, atol=1e-4)


def test_ik_out_of_reach_is_a_value_error(world):
    arm = world.arm
    with pytest.raises(ValueError, match="reach"):
        solve_ik(np.zeros(6), np.array([2.0, 0.0, 0.5]), np.eye(3), arm.base, arm.yaw)


@pytest.mark.parametrize("slot", [(1, 2), (3, 0)])
def test_pp_places_a_box_in_a_free_slot_within_1cm(world, slot):
    occupancy = np.zeros((4, 5), dtype=bool)
    neighbours = world.reset(occupancy)
    grasp = GraspState(0.01, 0.04, math.radians(5.0), world.obj.depth - 0.004)
    out = execute_place(world, slot, grasp, neighbours)
    assert out.mode == "PP"
    assert out.released and out.in_slot
    assert out.distance < 0.01
    assert abs(out.d_z - SHELF_HEIGHT) < 0.01
    assert out.theta_roll < 10.0 and out.theta_yaw < 10.0


def test_pp_between_four_neighbours_pushes_little(world):
    occupancy = np.ones((4, 5), dtype=bool)
    occupancy[1, 2] = False
    neighbours = world.reset(occupancy)
    grasp = GraspState(0.0, 0.045, 0.0, world.obj.depth - 0.004)
    out = execute_place(world, (1, 2), grasp, neighbours)
    assert out.in_slot
    assert out.distance < 0.01
    assert out.neighbour_push < 0.005


def test_pp_is_slower_than_pt_in_motion_time(world):
    grasp = GraspState(0.0, 0.045, 0.0, world.obj.depth - 0.004)
    occupancy = np.zeros((4, 5), dtype=bool)
    occupancy[1, 1] = occupancy[1, 3] = True
    slot = (1, 2)
    pp = execute_place(world, slot, grasp, world.reset(occupancy))
    start, release = action_to_angles(np.array([14, 11, 8, 10, 7, 9]))
    pt = execute_toss(world, slot, grasp, start, release, world.reset(occupancy))
    assert pt.motion_time < 0.75 * pp.motion_time


def test_out_of_reach_slot_is_a_failed_placement_not_an_error():
    from sb3_toss.envs.place import execute_place
    from sb3_toss.envs.robot import GraspState
    from sb3_toss.envs.scene import World
    from sb3_toss.objects import get_object

    obj = get_object("U3")  # 212 mm pitch: the far row lies beyond the arm's reach
    world = World(obj)
    try:
        world.reset()
        out = execute_place(world, (3, 2), GraspState(0.0, 0.04, 0.0, obj.depth - 0.004))
    finally:
        world.close()
    assert out.failure == "out of reach" and not out.in_slot and out.mode == "PP"
