"""A toss or a placement among boxes ends the same whatever the world did before it."""

import numpy as np
import pytest

from sb3_toss.envs.arrangement import Simulator, WorkerSpec, evaluation_set, run_tasks
from sb3_toss.envs.place import execute_place
from sb3_toss.envs.scene import World
from sb3_toss.envs.toss import execute_toss
from sb3_toss.envs.toss_env import ACTION_NVEC, action_to_angles
from sb3_toss.objects import get_object

OBJ = get_object("O1")
# One scene each of C5F2M3, C3F3M0, C4F3M1 and C5F3M2, of the kind pt-table tosses in (half the
# slots beyond the target's sides filled too).
SCENES = evaluation_set(OBJ, per_pattern=1, seed=3)[-4:]


def _end_state(world: World, out, neighbours: dict) -> np.ndarray:
    """Every number that says how an attempt ended: the box's pose and the boxes around it."""
    bodies = [world.flyer, world.held_box, *neighbours.values()]
    poses = [np.concatenate(world.sim.pose(b)) for b in bodies]
    return np.concatenate([*poses, [out.d_x, out.d_y, out.d_z, out.in_slot]])


def _toss(world: World, env, action: np.ndarray, crowded: bool = True) -> np.ndarray:
    neighbours = world.reset(env.occupancy if crowded else None)
    grasp = env.grasp_for(OBJ, 0)
    out = execute_toss(world, env.slot, grasp, *action_to_angles(action), neighbours)
    return _end_state(world, out, neighbours)


def test_a_toss_among_boxes_does_not_depend_on_the_tosses_before_it():
    rng = np.random.default_rng(0)
    actions = [rng.integers(0, ACTION_NVEC) for _ in SCENES]
    fresh = []
    for env, action in zip(SCENES, actions, strict=True):
        world = World(OBJ, arm="hand")
        fresh.append(_toss(world, env, action))
        world.close()
    world = World(OBJ, arm="hand")
    # Each toss again after other tosses, among boxes and in the empty container.
    for i, (env, action) in enumerate(zip(SCENES, actions, strict=True)):
        other = SCENES[(i + 1) % len(SCENES)]
        _toss(world, other, rng.integers(0, ACTION_NVEC))
        _toss(world, other, rng.integers(0, ACTION_NVEC), crowded=False)
        np.testing.assert_array_equal(_toss(world, env, action), fresh[i])
    world.close()


def test_a_placement_among_boxes_does_not_depend_on_what_came_before():
    def place(world: World, env) -> np.ndarray:
        neighbours = world.reset(env.occupancy)
        out = execute_place(world, env.slot, env.grasp_for(OBJ, 0), neighbours)
        return _end_state(world, out, neighbours)

    env, other = SCENES[0], SCENES[1]
    world = World(OBJ)
    fresh = place(world, env)
    place(world, other)
    _toss(world, other, np.asarray(ACTION_NVEC) // 2)
    np.testing.assert_array_equal(place(world, env), fresh)
    world.close()


@pytest.mark.slow
def test_two_worker_processes_give_what_one_gives():
    # Eight tasks make two chunks of four: the second worker starts in a new world on the
    # task that one process reaches after four others.
    tasks = [("O1", env, "PP", 0) for env in evaluation_set(OBJ, per_pattern=1, seed=3)[-8:]]
    sim = Simulator(OBJ, None)
    here = run_tasks(tasks, {"O1": sim}, n_jobs=1)
    sim.close()
    split = run_tasks(tasks, spec=WorkerSpec({}), n_jobs=2)
    assert [o.as_info() for o in split] == [o.as_info() for o in here]
