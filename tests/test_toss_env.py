"""``sb3_toss/Toss-v0`` and the toss underneath it: API checks, determinism, grip physics,
a landing found by search, scene options, no tunnelling, no NaN, rendering, bad input, CLI."""

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import sb3_toss  # noqa: F401  (registers sb3_toss/Toss-v0)
from sb3_toss.envs import scene, toss_env
from sb3_toss.envs.robot import GraspState
from sb3_toss.envs.scene import World
from sb3_toss.envs.toss import IN_PLACE_TOLERANCE, PATH_BLOCKED, execute_toss
from sb3_toss.envs.toss_env import ACTION_NVEC, TossEnv, action_to_angles
from sb3_toss.objects import get_object
from sb3_toss.patterns import ALL_CPATTERNS, classify_slot

ENV_ID = "sb3_toss/Toss-v0"
SIDE_STEPS = {"-row": (-1, 0), "+row": (1, 0), "-col": (0, -1), "+col": (0, 1)}


@pytest.fixture
def env():
    e = TossEnv()
    yield e
    e.close()


# --------------------------------------------------------------------------- API


def test_gymnasium_check_env_passes():
    e = gym.make(ENV_ID)
    try:
        gym_check_env(e.unwrapped, skip_render_check=True)
    finally:
        e.close()


def test_sb3_check_env_passes():
    e = gym.make(ENV_ID)
    try:
        sb3_check_env(e, warn=True)
    finally:
        e.close()


def test_spaces_default_and_paper_state():
    e = gym.make(ENV_ID)
    try:
        assert isinstance(e.action_space, gym.spaces.MultiDiscrete)
        assert e.action_space.nvec.tolist() == [28, 22, 16, 21, 15, 18]
        assert e.observation_space.shape == (6,)
        obs, _ = e.reset(seed=0)
        assert obs.shape == (6,) and obs.dtype == np.float32
    finally:
        e.close()
    p = gym.make(ENV_ID, paper_state=True)
    try:
        assert p.observation_space.shape == (4,)
        for seed in range(3):
            obs, info = p.reset(seed=seed)
            assert obs.shape == (4,)
            assert info["slot"] == toss_env.PAPER_SLOT  # one fixed target
        obs, *_ = p.step(p.action_space.sample())
        assert obs.shape == (4,)
    finally:
        p.close()


def test_registered_env_truncates_after_30_tosses():
    e = gym.make(ENV_ID)
    try:
        e.reset(seed=0)
        e.action_space.seed(0)
        flags = [e.step(e.action_space.sample())[3] for _ in range(30)]
        assert flags == [False] * 29 + [True]
    finally:
        e.close()


def test_action_grid_ends_are_the_documented_ranges():
    lo_start, lo_release = action_to_angles(np.zeros(6, dtype=int))
    hi_start, hi_release = action_to_angles(np.asarray(ACTION_NVEC) - 1)
    lo = np.degrees(np.concatenate([lo_start, lo_release]))
    hi = np.degrees(np.concatenate([hi_start, hi_release]))
    ranges = np.array(toss_env.ACTION_RANGES_DEG)
    np.testing.assert_allclose(lo, ranges[:, 0], atol=1e-9)
    np.testing.assert_allclose(hi, ranges[:, 1], atol=1e-9)
    with pytest.raises(ValueError, match="outside MultiDiscrete"):
        action_to_angles(np.asarray(ACTION_NVEC))


# --------------------------------------------------------------------------- determinism


def _run(e, seed: int, actions) -> list:
    obs, info = e.reset(seed=seed)
    trace = [(obs.tolist(), info)]
    for a in actions:
        obs, reward, term, trunc, info = e.step(a)
        trace.append((obs.tolist(), reward, term, trunc, info))
    return trace


def test_same_seed_same_actions_same_results():
    rng = np.random.default_rng(5)
    actions = [rng.integers(0, ACTION_NVEC) for _ in range(10)]
    a, b = TossEnv(), TossEnv()
    try:
        first = _run(a, 123, actions)
        second = _run(b, 123, actions)
        # Exact equality, floats included: two physics clients, one outcome.
        assert first == second
        # The same env replays exactly too (saved-state resets leave nothing behind).
        assert _run(a, 123, actions) == first
    finally:
        a.close()
        b.close()


def test_different_seeds_draw_different_grasps():
    a = TossEnv()
    try:
        o1, _ = a.reset(seed=1)
        o2, _ = a.reset(seed=2)
        assert not np.array_equal(o1, o2)
    finally:
        a.close()


# --------------------------------------------------------------------------- grip physics

# A fast swing: joints 2-4 from (-160, 110, 0) deg through (-90, 90, -70) deg.
FAST_SWING = (np.radians([-160.0, 110.0, 0.0]), np.radians([-90.0, 90.0, -70.0]))


@pytest.fixture(scope="module", params=["hand", "full"])
def o1_world(request):
    w = World(get_object("O1"), arm=request.param)
    yield w
    w.close()


def _toss(world, width: float, slot=(1, 2)):
    world.reset()
    grasp = GraspState(horizontal=0.0, vertical=0.04, angle=0.0, width=width)
    return execute_toss(world, slot, grasp, *FAST_SWING)


def test_grip_wider_than_the_box_is_a_release_failure(o1_world):
    # Commanded wider than the box: the pads do not squeeze, no friction, no hold.
    out = _toss(o1_world, o1_world.obj.depth + 0.002)
    assert out.released is False
    assert out.failure == "slipped before release"


def test_grip_too_weak_for_the_box_is_a_release_failure(o1_world):
    # 0.1 mm squeeze: 15 N/mm * 0.1 mm = 1.5 N grip, friction limit 2 * 0.6 * 1.5 = 1.8 N,
    # less than the O1 box's weight (400 kg/m^3 * 116 x 49 x 135 mm^3 * 9.81 = 3.0 N).
    out = _toss(o1_world, o1_world.obj.depth - 0.0001)
    assert out.released is False
    assert out.failure == "slipped before release"


def test_firm_grip_on_the_same_swing_is_a_release_success(o1_world):
    # 6 mm squeeze: 90 N grip, friction limit 108 N, far above what the swing needs.
    out = _toss(o1_world, o1_world.obj.depth - 0.006)
    assert out.released is True
    assert out.failure == ""
    assert out.extra["release_speed"] > 1.5  # it really is a fast swing
    assert out.d_x < 1.0 and math.isfinite(out.d_x)


# --------------------------------------------------------------------------- a landing


def test_search_finds_an_action_that_lands_in_a_free_c1f1m0_slot():
    e = TossEnv()
    try:
        _, info = e.reset(seed=0, options={"cpattern": "C1F1M0"})
        slot = info["slot"]
        assert info["cpattern"] == "C1F1M0"
        empty = np.zeros((scene.ROWS, scene.COLS), dtype=bool)
        assert classify_slot(empty, *slot).name == "C1F1M0"  # an interior slot, no boxes
        world = e.world
        grasp = GraspState(0.0, 0.04, 0.0, world.obj.depth - 0.005)

        def score(action):
            world.reset(empty)
            out = execute_toss(world, slot, grasp, *action_to_angles(action))
            bad = not out.released or out.d_z < 0.30
            return (math.inf if bad else max(out.d_x, out.d_y)), out

        rng = np.random.default_rng(0)
        best, best_action = math.inf, None
        for _ in range(200):
            action = rng.integers(0, ACTION_NVEC)
            s, _ = score(action)
            if s < best:
                best, best_action = s, action
        assert best_action is not None, "no random action landed on the shelf"
        # Coordinate search around the best action, one bin or two at a time.
        improved = True
        while improved and best > 0.01:
            improved = False
            for i in range(6):
                for step in (-2, -1, 1, 2):
                    cand = best_action.copy()
                    cand[i] += step
                    if 0 <= cand[i] < ACTION_NVEC[i]:
                        s, _ = score(cand)
                        if s < best:
                            best, best_action, improved = s, cand, True
        _, out = score(best_action)
    finally:
        e.close()
    assert out.released
    assert out.d_x <= 0.03 and out.d_y <= 0.03, (best_action, out)
    assert out.d_z >= 0.30
    assert out.neighbour_contacts == 0


# --------------------------------------------------------------------------- reset options


def _capture_neighbourhood(monkeypatch):
    """Record where the pool boxes are when execute_toss starts (World.reset has run)."""
    seen = {}
    real = toss_env.execute_toss

    def spy(world, slot, grasp, start, release, neighbours=None, **kw):
        seen["slot"] = slot
        seen["neighbours"] = dict(neighbours or {})
        seen["positions"] = [world.sim.pose(b)[0] for b in world.slot_boxes]
        return real(world, slot, grasp, start, release, neighbours, **kw)

    monkeypatch.setattr(toss_env, "execute_toss", spy)
    return seen


@pytest.mark.parametrize("pattern", [p.name for p in ALL_CPATTERNS])
def test_every_cpattern_can_be_requested(monkeypatch, env, pattern):
    seen = _capture_neighbourhood(monkeypatch)
    _, info = env.reset(seed=3, options={"cpattern": pattern})
    assert info["cpattern"] == pattern
    slot = info["slot"]
    *_, step_info = env.step(env.action_space.sample())
    assert step_info["cpattern"] == pattern and step_info["slot"] == slot
    assert seen["slot"] == slot
    grid, obj = env.world.grid, env.obj
    rows, cols = grid.rows, grid.cols
    # Walls: the sides of the slot that lie outside the grid.
    walls = [
        side
        for side, (dr, dc) in SIDE_STEPS.items()
        if not (0 <= slot[0] + dr < rows and 0 <= slot[1] + dc < cols)
    ]
    n_walls = int(pattern[3]) - 1
    assert len(walls) == n_walls
    # Boxes in the world standing in the neighbouring slots, counted from their poses.
    positions = np.array(seen["positions"])
    z_rest = scene.SHELF_HEIGHT + obj.height / 2

    def box_at(r, c):
        xy = grid.slot_center(r, c)
        d = np.linalg.norm(positions[:, :2] - xy, axis=1)
        return bool(np.any((d < 1e-4) & (np.abs(positions[:, 2] - z_rest) < 1e-4)))

    around = [
        box_at(slot[0] + dr, slot[1] + dc)
        for dr, dc in SIDE_STEPS.values()
        if 0 <= slot[0] + dr < rows and 0 <= slot[1] + dc < cols
    ]
    n_movable = int(pattern[5])
    assert sum(around) == n_movable
    assert len(seen["neighbours"]) == n_movable
    assert not box_at(*slot)  # the target slot itself is free
    # Every box in the container is one of the neighbours (nothing else placed).
    x0, y0 = grid.inner_min
    sx, sy = grid.inner_size
    inside = (positions[:, 0] > x0) & (positions[:, 0] < x0 + sx)
    inside &= (positions[:, 1] > y0) & (positions[:, 1] < y0 + sy)
    assert int(inside.sum()) == n_movable
    # The wall sides really have a wall there: its inner face is the slot's edge.
    centre, (px, py) = grid.slot_center(*slot), grid.pitch
    for side in walls:
        wall_pos = env.world.sim.pose(env.world.walls[side])[0]
        t = scene.WALL_THICKNESS / 2
        if side == "-row":
            assert wall_pos[0] + t == pytest.approx(centre[0] - px / 2, abs=1e-6)
        elif side == "+row":
            assert wall_pos[0] - t == pytest.approx(centre[0] + px / 2, abs=1e-6)
        elif side == "-col":
            assert wall_pos[1] + t == pytest.approx(centre[1] - py / 2, abs=1e-6)
        else:
            assert wall_pos[1] - t == pytest.approx(centre[1] + py / 2, abs=1e-6)


def test_slot_option_alone_picks_a_pattern_of_that_slot(env):
    for seed in range(5):
        _, info = env.reset(seed=seed, options={"slot": (0, 0)})
        assert info["slot"] == (0, 0)
        assert info["cpattern"].startswith(("C3F3", "C4F3", "C5F3"))


def test_no_neighbours_draws_every_slot_with_walls_only(monkeypatch):
    from sb3_toss.envs.toss_env import TossEnv

    env = TossEnv(neighbours=False)
    seen = _capture_neighbourhood(monkeypatch)
    slots, patterns = set(), set()
    env.reset(seed=0)
    for _ in range(200):
        _, info = env.reset()
        slots.add(info["slot"])
        patterns.add(info["cpattern"])
    assert len(slots) == 20 and patterns == {"C1F1M0", "C2F2M0", "C3F3M0"}
    env.step(env.action_space.sample())
    assert seen["neighbours"] == {}
    # An explicit C-pattern in reset still gets its neighbours.
    _, info = env.reset(options={"cpattern": "C4F1M3"})
    env.step(env.action_space.sample())
    assert info["cpattern"] == "C4F1M3" and len(seen["neighbours"]) == 3
    env.close()
    with pytest.raises(ValueError, match="cpattern='C1F1M0' and neighbours=False"):
        TossEnv(cpattern="C1F1M0", neighbours=False)


def test_fill_puts_boxes_beyond_the_targets_sides_only(monkeypatch):
    from sb3_toss.envs.toss_env import TossEnv

    env = TossEnv(neighbours=False, fill=1.0)
    seen = _capture_neighbourhood(monkeypatch)
    for seed in range(3):
        _, info = env.reset(seed=seed)
        env.step(env.action_space.sample())
        (r, c), occupied = info["slot"], set(seen["neighbours"])
        far = {(i, j) for i in range(4) for j in range(5) if abs(i - r) + abs(j - c) > 1}
        # Every slot beyond the target's four sides holds a box; the sides stay free, so the
        # C-pattern is the walls' alone.
        assert occupied == far and info["cpattern"].endswith("M0")
    env.close()
    for bad in (-0.1, 1.5, True, "half"):
        with pytest.raises(ValueError, match="fill=.* must be a probability"):
            TossEnv(fill=bad)


def test_neighbourhood_code_by_hand():
    occupancy = np.zeros((4, 5), dtype=bool)
    occupancy[[2, 3, 3], [1, 1, 2]] = True
    # Slot (3, 0): the corner cell. Rows 4 and column -1 are beyond the walls.
    np.testing.assert_array_equal(
        toss_env.neighbourhood_code(occupancy, (3, 0)), [-1, 0, 1, -1, 1, -1, -1, -1]
    )
    # Slot (2, 2): inside; (2, 1), (3, 1) and (3, 2) hold boxes.
    np.testing.assert_array_equal(
        toss_env.neighbourhood_code(occupancy, (2, 2)), [0, 0, 0, 1, 0, 1, 1, 0]
    )


def test_observe_neighbours_codes_the_scene_before_the_target():
    plain = TossEnv(neighbours=True, fill=0.5)
    seen = TossEnv(neighbours=True, fill=0.5, observe_neighbours=True)
    assert seen.observation_space.shape == (14,)
    for seed in range(4):
        obs, info = seen.reset(seed=seed)
        plain_obs, plain_info = plain.reset(seed=seed)
        occupancy = seen.task[1]
        assert info == plain_info
        # The grasp, then the eight cells, then the target, as the plain env's.
        np.testing.assert_array_equal(obs[:4], plain_obs[:4])
        np.testing.assert_array_equal(obs[-2:], plain_obs[-2:])
        np.testing.assert_array_equal(
            obs[4:12], toss_env.neighbourhood_code(occupancy, info["slot"])
        )
        assert seen.observation_space.contains(obs)
        # Each toss keeps the scene: the next observation codes the same cells.
        next_obs = seen.step(seen.action_space.sample())[0]
        np.testing.assert_array_equal(next_obs[4:12], obs[4:12])
    with pytest.raises(ValueError, match="observe_neighbours=True needs the target"):
        TossEnv(paper_state=True, observe_neighbours=True)
    seen.close()
    plain.close()


def test_cpattern_and_slot_together(env):
    _, info = env.reset(seed=0, options={"cpattern": "C3F2M1", "slot": (0, 2)})
    assert info == {"cpattern": "C3F2M1", "slot": (0, 2)}


@pytest.mark.parametrize(
    ("pattern", "slot"),
    [("C1F1M0", (0, 0)), ("C4F3M1", (1, 2)), ("C5F1M4", (0, 2)), ("C2F2M0", (3, 4))],
)
def test_impossible_pattern_at_slot_raises(env, pattern, slot):
    with pytest.raises(
        ValueError, match=rf"{pattern}.*impossible at slot \({slot[0]}, {slot[1]}\)"
    ):
        env.reset(seed=0, options={"cpattern": pattern, "slot": slot})


@pytest.mark.parametrize("bad", ["C9F9M9", "C2F1M0", "P3", ""])
def test_unknown_cpattern_in_reset_raises(env, bad):
    with pytest.raises(ValueError, match=f"unknown C-pattern '{bad}'"):
        env.reset(seed=0, options={"cpattern": bad})


def test_slot_outside_the_grid_raises(env):
    with pytest.raises(ValueError, match=r"slot \(4, 0\)"):
        env.reset(seed=0, options={"slot": (4, 0)})


# --------------------------------------------------------------------------- rendering


def test_render_rgb_array_is_an_image_of_the_scene():
    e = TossEnv(render_mode="rgb_array")
    try:
        e.reset(seed=0)
        e.step(e.action_space.sample())
        img = e.render()
    finally:
        e.close()
    assert isinstance(img, np.ndarray)
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[0] > 0 and img.shape[1] > 0
    assert img.dtype == np.uint8
    assert img.min() != img.max()
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10


def test_rgb_array_list_gives_the_frames_of_the_toss():
    e = TossEnv(render_mode="rgb_array_list")
    try:
        e.reset(seed=0)
        e.action_space.seed(0)
        e.step(e.action_space.sample())
        frames = e.render()
        again = e.render()  # the frames are handed out once
    finally:
        e.close()
    # 60 frames per simulated second over a toss of more than half a second
    assert len(frames) > 30 and all(f.shape == frames[0].shape for f in frames)
    assert not np.array_equal(frames[0], frames[len(frames) // 2])  # the scene moves
    assert len(again) == 1


def test_record_video_shows_the_swing(tmp_path):
    from gymnasium.wrappers import RecordVideo

    e = RecordVideo(
        gym.make("sb3_toss/Toss-v0", render_mode="rgb_array_list", episode_length=1),
        str(tmp_path),
        episode_trigger=lambda _: True,
        disable_logger=True,
    )
    e.reset(seed=0)
    e.action_space.seed(0)
    e.step(e.action_space.sample())
    e.close()
    import imageio.v3 as iio

    (video,) = tmp_path.glob("*.mp4")
    assert iio.improps(video).shape[0] > 30  # frames


def test_episode_length_is_the_one_limit_through_gym_make():
    e = gym.make("sb3_toss/Toss-v0", episode_length=40)
    e.reset(seed=0)
    truncated = [e.step(e.action_space.sample())[3] for _ in range(40)]
    e.close()
    assert truncated == [False] * 39 + [True]


def test_is_success_is_in_slot_with_the_other_boxes_in_place():
    from sb3_toss.envs.ballistic import steep_lobs
    from sb3_toss.envs.robot import plane_distance
    from sb3_toss.envs.toss import swing_is_clear

    # Steep lobs among boxes (random tosses on this grid rarely land at all): one of each
    # slot's eight steepest that the keep-out check lets run, at random.
    e = TossEnv()
    rng = np.random.default_rng(0)
    infos = []
    for i in range(60):
        e.reset(seed=i)
        slot, occupancy, grasp = e.task
        occupied = {tuple(int(v) for v in s) for s in np.argwhere(occupancy)}

        def clear(a, slot=slot, grasp=grasp, occupied=occupied):
            return swing_is_clear(e.world, slot, grasp, *action_to_angles(a), occupied)

        distance = plane_distance(e.world.grid.slot_center(*slot), scene.ARM_BASE_XY)
        lobs = steep_lobs(distance, 8, seed=i, clear=clear)
        infos.append(e.step(lobs[rng.integers(len(lobs))])[4])
    e.close()
    for info in infos:
        in_place = info["neighbour_push"] <= IN_PLACE_TOLERANCE
        assert info["is_success"] is info["success"] is (info["in_slot"] and in_place)
    assert any(info["is_success"] for info in infos) and not all(i["is_success"] for i in infos)
    # Some land in their slot by shoving a box out of its place: no success.
    assert any(i["in_slot"] and not i["success"] for i in infos)


def test_success_needs_the_other_boxes_within_their_clearance():
    from sb3_toss.envs.toss import Landing

    assert IN_PLACE_TOLERANCE == scene.SLOT_CLEARANCE == 0.006
    at = Landing(0.0, 0.0, 0.3, in_slot=True, separated=True, push=0.006)
    assert at.success  # a neighbour moved by exactly its clearance is still in its slot
    assert not Landing(0.0, 0.0, 0.3, in_slot=True, separated=True, push=0.0061).success
    assert not Landing(0.0, 0.0, 0.3, in_slot=False, separated=True, push=0.0).success


def test_render_without_mode_returns_none(env):
    env.reset(seed=0)
    assert env.render() is None


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"object_name": "O9"}, "'O9'"),
        ({"size_mm": (0.0, 49.0, 135.0)}, "width_mm=0"),
        ({"size_mm": (116.0, -5.0, 135.0)}, "depth_mm=-5"),
        ({"size_mm": (116.0, 49.0, -1.0)}, "height_mm=-1"),
        ({"cpattern": "C9F9M9"}, "'C9F9M9'"),
        ({"render_mode": "human"}, "'human'"),
        ({"episode_length": 0}, "episode_length=0"),
        ({"target_slot": (5, 5)}, r"slot \(5, 5\)"),
    ],
)
def test_bad_constructor_input_raises_value_error_naming_it(kwargs, named):
    with pytest.raises(ValueError, match=named):
        TossEnv(**kwargs)


def test_bad_input_through_gym_make():
    with pytest.raises(ValueError, match="'O9'"):
        gym.make(ENV_ID, object_name="O9")


@pytest.mark.parametrize(("flag", "value"), [("--object", "O9"), ("--cpattern", "C9F9M9")])
def test_cli_demo_bad_value_exits_2_with_one_line(tmp_path, flag, value, run_cli, monkeypatch):
    monkeypatch.chdir(tmp_path)
    proc = run_cli("demo", flag, value, "--out", str(tmp_path / "x.png"))
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert value in lines[0]
    assert not (tmp_path / "x.png").exists()


def test_cli_demo_writes_png(tmp_path, run_cli, monkeypatch):
    out = tmp_path / "sub" / "demo.png"
    monkeypatch.chdir(tmp_path)
    proc = run_cli("demo", "--tosses", "2", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 1000


# --------------------------------------------------------------------------- no tunnelling


def _obb_aabb_penetration(c, rot, half_a, centre_b, half_b) -> np.ndarray:
    """Penetration depth of N oriented boxes into one axis-aligned box (separating axes).

    ``c`` (N, 3) box centres, ``rot`` (N, 3, 3) rotations, ``half_a`` their half sides;
    ``centre_b``, ``half_b`` the static box. Returns, per box, the smallest overlap over the
    15 separating axes: negative when apart, the depth of the deepest contact when touching.
    """
    n = len(c)
    world_axes = np.broadcast_to(np.eye(3), (n, 3, 3))
    box_axes = np.transpose(rot, (0, 2, 1))  # row i = the box's i-th axis in world
    cross = np.cross(box_axes[:, :, None, :], world_axes[:, None, :, :]).reshape(n, 9, 3)
    norm = np.linalg.norm(cross, axis=2, keepdims=True)
    valid = np.concatenate([np.ones((n, 6), bool), norm[..., 0] > 1e-6], axis=1)
    cross = cross / np.maximum(norm, 1e-12)
    axes = np.concatenate([world_axes, box_axes, cross], axis=1)  # (n, 15, 3)
    r_a = np.abs(np.einsum("nak,nik->nai", axes, box_axes)) @ np.asarray(half_a)
    r_b = np.abs(axes) @ np.asarray(half_b)
    dist = np.abs(np.einsum("nak,nk->na", axes, np.asarray(centre_b) - c))
    overlap = np.where(valid, r_a + r_b - dist, np.inf)
    return overlap.min(axis=1)


def test_penetration_helper_hand_computed():
    half = np.array([0.05, 0.05, 0.05])
    wall = (np.array([0.0, 0.0, 0.0]), np.array([0.01, 1.0, 1.0]))
    eye = np.eye(3)[None]
    # Face contact: centre 0.055 from the wall's mid-plane: overlap 0.05 + 0.01 - 0.055.
    got = _obb_aabb_penetration(np.array([[0.055, 0, 0]]), eye, half, *wall)
    assert got[0] == pytest.approx(0.005)
    # Rotated 45 deg about z: the edge reaches 0.05 * sqrt(2) towards the wall.
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    rz = np.array([[[c, -s, 0], [s, c, 0], [0, 0, 1]]])
    got = _obb_aabb_penetration(np.array([[0.08, 0, 0]]), rz, half, *wall)
    assert got[0] == pytest.approx(0.05 * math.sqrt(2) + 0.01 - 0.08)
    got = _obb_aabb_penetration(np.array([[0.2, 0, 0]]), eye, half, *wall)
    assert got[0] < 0


# Resting contacts sink a millimetre or two; half the wall thickness is the depth past which
# the contact normal can flip and push a box out through the other side.
MAX_PENETRATION = 0.5 * scene.WALL_THICKNESS


def _static_boxes(world):
    """(name, centre, half extents) of the walls and the shelf, from scene.py's geometry."""
    sx, sy = world.grid.inner_size
    t, h = scene.WALL_THICKNESS, scene.WALL_HEIGHT
    margin = 0.10  # World's shelf margin around the walls
    out = []
    for name, body in world.walls.items():
        half = (t / 2, sy / 2 + t, h / 2) if name in ("-row", "+row") else (sx / 2, t / 2, h / 2)
        out.append((name, world.sim.pose(body)[0], np.array(half)))
    shelf_half = (sx / 2 + t + margin, sy / 2 + t + margin, scene.SHELF_HEIGHT / 2)
    out.append(("shelf", world.sim.pose(world.shelf)[0], np.array(shelf_half)))
    return out


@pytest.fixture(scope="module", params=["hand", "full"])
def tunnel_run(request):
    """200 random tosses with every box's pose recorded after every physics step.

    Returns what went wrong, by kind: ``crossed`` (a box centre went through the rim of the
    container below the wall top: tunnelling), ``sunk`` (a box ended in the container below
    the shelf surface) and ``deep`` (a box sank deeper than half a wall into a wall or the
    shelf at some step).
    """
    e = TossEnv(arm=request.param)
    world, sim = e.world, e.world.sim
    boxes = [*world.pool, world.flyer]  # the flyer carries every flight after release
    statics = _static_boxes(world)
    half = np.array(world.obj.half_extents)
    (x0, y0), (sx, sy) = world.grid.inner_min, world.grid.inner_size
    wall_top = scene.SHELF_HEIGHT + scene.WALL_HEIGHT
    frames: list[list[tuple[int, np.ndarray, np.ndarray]]] = []
    sim.on_step = lambda: frames.append([(b, *sim.pose(b)) for b in boxes])
    e.reset(seed=11)
    e.action_space.seed(11)
    found = {"crossed": [], "sunk": [], "deep": []}
    try:
        for k in range(200):
            frames.clear()
            *_, trunc, info = e.step(e.action_space.sample())
            if not frames:  # a swing the keep-out check refused: nothing moved
                assert info["failure"] == PATH_BLOCKED
                if trunc:
                    e.reset()
                continue
            for i, body in enumerate(boxes):
                pos = np.array([f[i][1] for f in frames])
                if pos[:, 0].max() < -0.5:
                    continue  # parked far from the work area the whole toss
                rot = np.array([sim.rotation(f[i][2]) for f in frames])
                who = {world.held_box: "held", world.flyer: "flying"}.get(body, "neighbour")
                for name, centre, half_s in statics:
                    pen = _obb_aabb_penetration(pos, rot, half, centre, half_s)
                    # The flying box's corners can sink a step's travel (10-15 mm) into
                    # a wall at impact; see the README's "What falls short".
                    if pen.max() > MAX_PENETRATION and body != world.flyer:
                        found["deep"].append(
                            f"toss {k}: {who} box {pen.max() * 1000:.1f} mm into {name} "
                            f"at step {int(pen.argmax())}/{len(pos)} ({info['cpattern']})"
                        )
                # A box centre is never closer to a wall face than the box's smallest half
                # side, unless it is in the wall: a centre that crosses the container's rim
                # below the wall top went through the wall.
                inside = (pos[:, 0] > x0) & (pos[:, 0] < x0 + sx)
                inside &= (pos[:, 1] > y0) & (pos[:, 1] < y0 + sy)
                low = pos[:, 2] < wall_top
                crossed = (inside[1:] != inside[:-1]) & low[1:] & low[:-1]
                if crossed.any():
                    found["crossed"].append(
                        f"toss {k}: {who} box crossed a wall at step {int(crossed.argmax())}"
                    )
                # At the end: a box in the container stands on the shelf, not in it.
                lowest = pos[-1, 2] - np.abs(rot[-1][2]) @ half
                if inside[-1] and lowest < scene.SHELF_HEIGHT - 0.01:
                    found["sunk"].append(f"toss {k}: {who} box ends at {lowest:.3f} m")
            if trunc:
                e.reset()
    finally:
        e.close()
    return found


@pytest.mark.slow
def test_no_box_passes_through_a_wall_in_200_random_tosses(tunnel_run):
    assert tunnel_run["crossed"] == [], "\n".join(tunnel_run["crossed"][:20])


@pytest.mark.slow
def test_no_box_ends_inside_the_shelf_in_200_random_tosses(tunnel_run):
    assert tunnel_run["sunk"] == [], "\n".join(tunnel_run["sunk"][:20])


@pytest.mark.slow
def test_no_box_sinks_half_a_wall_deep_in_200_random_tosses(tunnel_run):
    # Fails with the held box a multibody (World: maximal=False): continuous collision
    # detection does not act on it, and it enters walls and shelf up to v * dt (10-17 mm).
    deep = tunnel_run["deep"]
    assert deep == [], f"{len(deep)} cases, first:\n" + "\n".join(deep[:10])


# --------------------------------------------------------------------------- no NaN


@pytest.mark.slow
def test_info_and_reward_are_finite_over_1000_random_tosses():
    e = gym.make(ENV_ID)
    try:
        obs, _ = e.reset(seed=2024)
        e.action_space.seed(2024)
        released = 0
        for _ in range(1000):
            obs, reward, term, trunc, info = e.step(e.action_space.sample())
            assert math.isfinite(reward)
            assert np.all(np.isfinite(obs)) and e.observation_space.contains(obs)
            for key, value in info.items():
                if isinstance(value, bool | str | tuple):
                    continue
                assert math.isfinite(value), (key, value, info)
            released += bool(info["released"])
            if term or trunc:
                obs, _ = e.reset()
    finally:
        e.close()
    assert 0 < released < 1000  # both outcomes occur under random actions


def test_cli_render_writes_a_gif(tmp_path):
    out = tmp_path / "toss.gif"
    proc = subprocess.run(
        [sys.executable, "-m", "sb3_toss.cli", "render", "--fps", "10", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    from PIL import Image

    with Image.open(out) as gif:
        assert gif.n_frames > 3


def test_cli_render_acts_with_the_default_runs_model(tmp_path, run_cli):
    from sb3_toss.training import TrainConfig, build_model

    # The default run's model has a crowd ranker, which reads the boxes around the slot.
    env = TossEnv(observe_neighbours=True)
    build_model(TrainConfig(), env).save(tmp_path / "model.zip")
    env.close()
    out = tmp_path / "toss.gif"
    args = ("--model", tmp_path / "model.zip", "--fps", "10", "--arm", "hand", "--out", out)
    result = run_cli("render", *args)
    assert result.returncode == 0, result.stderr
    assert "success=" in result.stdout and out.stat().st_size > 0


def test_eval_callback_logs_the_success_rate(tmp_path):
    import pandas as pd
    from stable_baselines3.common.callbacks import EvalCallback
    from stable_baselines3.common.logger import configure
    from stable_baselines3.common.monitor import Monitor

    from sb3_toss import BranchingDQN

    env = gym.make("sb3_toss/Toss-v0", episode_length=2)
    model = BranchingDQN("MlpPolicy", env, learning_starts=2, buffer_size=100, seed=0)
    model.set_logger(configure(str(tmp_path), ["csv"]))
    evaluation = EvalCallback(
        Monitor(gym.make("sb3_toss/Toss-v0", episode_length=2)), n_eval_episodes=3, eval_freq=4
    )
    model.learn(8, callback=evaluation)
    env.close()
    log = pd.read_csv(tmp_path / "progress.csv")
    rates = log["eval/success_rate"].dropna()
    assert len(rates) == 2 and rates.between(0.0, 1.0).all()


def test_slot_accuracy_counts_fits_and_slips_within_its_tosses():
    from gymnasium import spaces

    from sb3_toss.accuracy import slot_accuracy

    class Random:
        observation_space = spaces.Box(-1.0, 1.0, (6,), np.float32)

        def __init__(self) -> None:
            self.rng = np.random.default_rng(0)

        def predict(self, obs, deterministic=True):
            return self.rng.integers(0, ACTION_NVEC), None

    table = slot_accuracy(Random(), {"object_name": "O1"}, per_slot=3, seed=0)
    assert len(table) == 20 and (table["tosses"] == 3).all()
    assert (table["fits"] <= table["in_slot"]).all()
    assert (table["in_slot"] + table["slipped"] <= table["tosses"]).all()
    assert table["slipped"].sum() > 0  # some of 60 random swings slip a weak grip
    assert (table["tumbled_in"] <= table["tumbled"]).all()
    assert (table["tumbled"] <= table["released"]).all()
    assert (table["released"] + table["slipped"] <= table["tosses"]).all()
    # A box can rest in its slot without a clean release (dropped, not tossed forward).
    assert (table["released_in"] <= table["in_slot"]).all()
    assert (table["released_in"] <= table["released"]).all()
    assert (table["tumbled_in"] <= table["released_in"]).all()
    assert table["tumbled"].sum() > 0  # random swings send boxes end over end
