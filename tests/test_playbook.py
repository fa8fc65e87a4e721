"""The crowd playbook: its combinations, how the model acts on it, save/load, the build."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch as th

from sb3_toss.bdqn import BranchingDQN
from sb3_toss.envs.playbook import (
    LOG_COLUMNS,
    LONG_ROUNDS,
    MODEL,
    OPEN_FULL_AT,
    OPEN_ROUNDS,
    ROUNDS,
    build_open_book,
    build_playbook,
    check_rounds,
    combinations,
    most_tosses,
    scaled,
)
from sb3_toss.envs.toss_env import TossEnv, draw_grasp, make_observation
from sb3_toss.errors import UsageError
from sb3_toss.models import load_toss_model
from sb3_toss.objects import get_object
from sb3_toss.patterns import parse_cpattern
from sb3_toss.training import (
    TrainConfig,
    build_model,
    policy_kwargs,
    train,
)

O1 = get_object("O1")


def test_every_crowded_combination_once():
    combos = combinations()
    # 6 inner slots with 1-4 boxes beside them, 10 edge slots with 1-3, 4 corners with 1-2.
    assert len(combos) == 6 * 4 + 10 * 3 + 4 * 2 == 62
    assert len(set((s, p.name) for s, p in combos)) == 62
    assert {p.n_movable for s, p in combos if s == (1, 2)} == {1, 2, 3, 4}
    assert {p.n_movable for s, p in combos if s == (0, 0)} == {1, 2}
    with pytest.raises(UsageError, match="ending in 1"):
        check_rounds([(4, 2)])


def test_the_diagonal_entries_add_each_slots_pattern_of_walls_alone():
    combos = combinations(diagonal=True)
    assert len(combos) == 62 + 20
    alone = {s: p.name for s, p in combos if p.n_movable == 0}
    assert len(alone) == 20
    assert alone[(1, 2)] == "C1F1M0" and alone[(0, 2)] == "C2F2M0" and alone[(3, 4)] == "C3F3M0"
    assert [c for c in combos if c[1].n_movable] == combinations()


def test_the_most_tosses_a_playbook_can_make_by_hand():
    # 32 candidates, 32 lobs and the model: 65 x 2 scenes, then 8 x 8, then 3 x 16 = 242 per
    # combination, 82 combinations with the diagonal entries.
    assert most_tosses(6000) == 242 * 82 == 19844
    assert most_tosses(60000) == most_tosses(6000)
    # 3,490 crowd tosses: share 0.5817, 19 candidates (39 with the lobs and the model), rounds
    # of 1, 5 and 9 scenes: 39 + 8 x 5 + 3 x 9 = 106 per combination.
    assert most_tosses(3490) == 106 * 82 == 8692
    # The model's 32 alone, 62 combinations: 32 x 2 + 8 x 8 + 3 x 16 = 176.
    plain = most_tosses(6000, lobs=False, diagonal=False, model_candidate=False)
    assert plain == 176 * 62
    # Fewer candidates than a round keeps: all of them go on.
    assert most_tosses(6000, ((2, 8), (1, 1)), lobs=False, model_candidate=False) == (
        (32 * 2 + 8) * 82
    )
    assert most_tosses(100) == (5 + 5 + 3) * 82  # 2 candidates, 1 scene a round


@pytest.fixture(scope="module")
def playbook_model():
    env = TossEnv(observe_neighbours=True)
    model = build_model(TrainConfig(crowd_playbook=True, seed=3), env)
    yield model, env
    env.close()


def observation(env, slot, boxes):
    occupancy = np.zeros((4, 5), dtype=bool)
    for cell in boxes:
        occupancy[cell] = True
    grasp = draw_grasp(O1, np.random.default_rng(1))
    return make_observation(grasp, O1, env.world.grid, slot, False, occupancy)


def test_the_playbook_acts_where_boxes_stand_beside_its_slot(playbook_model, tmp_path):
    model, env = playbook_model
    assert model.q_net.crowd["playbook"] == [4, 5] and model.q_net.crowd["diagonal"]
    assert model.q_net.playbook.shape == (20, 5, 6)
    entry, diagonal = np.array([1, 2, 3, 4, 5, 6]), np.array([6, 5, 4, 3, 2, 1])
    with th.no_grad():
        model.q_net.playbook[1 * 5 + 2, 2] = th.as_tensor(entry)  # slot (1, 2), two boxes
        model.q_net.playbook[1 * 5 + 2, 0] = th.as_tensor(diagonal)  # diagonal ones alone
    two_beside = observation(env, (1, 2), [(0, 2), (1, 3), (0, 1)])
    np.testing.assert_array_equal(model.predict(two_beside, deterministic=True)[0], entry)
    at_corners = observation(env, (1, 2), [(0, 1), (2, 3)])
    np.testing.assert_array_equal(model.predict(at_corners, deterministic=True)[0], diagonal)
    # Not for one box beside it (no entry), nor no box around it, nor another slot: the
    # critic's.
    critic = [
        observation(env, (1, 2), [(0, 2)]),
        observation(env, (1, 2), [(3, 2)]),
        observation(env, (2, 2), [(1, 2), (2, 3)]),
    ]
    for obs in critic:
        action = model.predict(obs, deterministic=True)[0]
        assert not np.array_equal(action, entry) and not np.array_equal(action, diagonal)
        with th.no_grad():
            saved = model.q_net.playbook.clone()
            model.q_net.playbook.fill_(-1)
            np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], action)
            model.q_net.playbook.copy_(saved)
    # A target between slots (an unknown box coded in this box's container) is no slot.
    off = two_beside.copy()
    off[-1] += 0.05
    assert not np.array_equal(model.predict(off, deterministic=True)[0], entry)
    # Saved with the weights: a fresh load acts the same, playbook included.
    model.save(tmp_path / "m.zip")
    loaded = load_toss_model(tmp_path / "m.zip")
    batch = np.stack([two_beside, at_corners, *critic, off])
    np.testing.assert_array_equal(
        loaded.predict(batch, deterministic=True)[0], model.predict(batch, deterministic=True)[0]
    )


def test_a_playbook_without_diagonal_entries_acts_as_before(playbook_model):
    _, env = playbook_model
    config = TrainConfig(crowd_playbook=True, seed=3, playbook_diagonal=False)
    assert "diagonal" not in policy_kwargs(config, O1)["crowd"]  # as models saved before
    model = build_model(config, env)
    assert model.q_net.playbook.shape == (20, 4, 6) and not model.q_net.crowd["diagonal"]
    entry = np.array([1, 2, 3, 4, 5, 6])
    with th.no_grad():
        model.q_net.playbook[1 * 5 + 2, 0] = th.as_tensor(entry)  # one box beside (1, 2)
    one_beside = observation(env, (1, 2), [(0, 2), (0, 1)])
    np.testing.assert_array_equal(model.predict(one_beside, deterministic=True)[0], entry)
    # Boxes at the corners alone: no entry, the ranker's choice.
    at_corners = observation(env, (1, 2), [(0, 1), (2, 3)])
    assert not np.array_equal(model.predict(at_corners, deterministic=True)[0], entry)
    base = policy_kwargs(TrainConfig(crowd_playbook=True), O1)
    no_book = {k: v for k, v in base["crowd"].items() if k != "playbook"}
    bad_specs = {
        "diagonal=True is an entry of the playbook": {**no_book, "diagonal": True},
        "crowd diagonal=1 must be true or false": {**base["crowd"], "diagonal": 1},
    }
    for message, crowd in bad_specs.items():
        with pytest.raises(UsageError, match=message):
            BranchingDQN("MlpPolicy", env, policy_kwargs={**base, "crowd": crowd})
    for key in ("playbook_diagonal", "playbook_model"):
        assert getattr(TrainConfig(), key)
        with pytest.raises(UsageError, match=key):
            TrainConfig(**{key: "yes"})


def test_the_model_itself_competes_and_keeps_a_tie(playbook_model, tmp_path):
    model, _ = playbook_model
    path = str(tmp_path / "model.zip")
    with th.no_grad():
        model.q_net.playbook.fill_(-1)
    model.save(path)
    kwargs = {"object_name": "O1", "arm": "hand"}
    book, log = build_playbook(
        path, kwargs, 5, rounds=[(2, 1)], candidates=1, diagonal=True, model_candidate=True
    )
    log = pd.DataFrame(log, columns=list(LOG_COLUMNS))
    assert len(log.groupby(["row", "col", "cpattern"])) == 82
    first = log.groupby(["row", "col", "cpattern"]).head(1)
    assert (first["action"] == MODEL).all() and (first["tosses"] == 2).all()  # first, every scene
    for (row, col, name), rows in log.groupby(["row", "col", "cpattern"]):
        level = parse_cpattern(name).n_movable  # 0 for the diagonal entry, first
        chosen = rows[rows["chosen"]].iloc[0]
        model_row = rows.iloc[0]
        if chosen["action"] == MODEL:
            assert (book[row * 5 + col, level] == -1).all()
            # Kept on a tie: no candidate landed more often than the model's own choice.
            assert rows["landed"].max() == model_row["landed"]
        else:
            assert chosen["landed"] > model_row["landed"]
            bins = np.array(chosen["action"].split(), dtype=int) - model.q_net.action_start.numpy()
            np.testing.assert_array_equal(book[row * 5 + col, level], bins)


def test_the_open_book_acts_where_no_box_is_around_its_slot(playbook_model, tmp_path):
    model, env = playbook_model
    assert model.q_net.crowd["open"] and model.q_net.open_book.shape == (20, 6)
    entry = np.array([2, 4, 6, 8, 10, 12])
    with th.no_grad():
        saved = model.q_net.open_book.clone()
        model.q_net.open_book[1 * 5 + 2] = th.as_tensor(entry)  # slot (1, 2)
    try:
        alone = observation(env, (1, 2), [])
        far_box = observation(env, (1, 2), [(3, 4)])  # beyond the eight cells: still open
        np.testing.assert_array_equal(model.predict(alone, deterministic=True)[0], entry)
        np.testing.assert_array_equal(model.predict(far_box, deterministic=True)[0], entry)
        # A box at a corner of the slot, another slot, a target between slots: not the entry.
        off = alone.copy()
        off[-1] += 0.05
        others = [observation(env, (1, 2), [(0, 1)]), observation(env, (2, 2), []), off]
        for obs in others:
            assert not np.array_equal(model.predict(obs, deterministic=True)[0], entry)
        # Saved with the weights: a fresh load acts the same.
        model.save(tmp_path / "m.zip")
        loaded = load_toss_model(tmp_path / "m.zip")
        np.testing.assert_array_equal(loaded.q_net.open_book.numpy(), model.q_net.open_book)
        batch = np.stack([alone, far_box, *others])
        np.testing.assert_array_equal(
            loaded.predict(batch, deterministic=True)[0],
            model.predict(batch, deterministic=True)[0],
        )
    finally:
        with th.no_grad():
            model.q_net.open_book.copy_(saved)
    # Without it, as models saved before: no "open" in the spec, no book, the critic's.
    config = TrainConfig(crowd_playbook=True, seed=3, playbook_open=False)
    assert "open" not in policy_kwargs(config, O1)["crowd"]
    plain = build_model(config, env)
    assert not plain.q_net.crowd["open"] and not hasattr(plain.q_net, "open_book")
    assert not np.array_equal(plain.predict(alone, deterministic=True)[0], entry)
    base = policy_kwargs(TrainConfig(crowd_playbook=True), O1)
    no_book = {k: v for k, v in base["crowd"].items() if k not in ("playbook", "diagonal")}
    with pytest.raises(UsageError, match="crowd open=True is an entry of the playbook"):
        BranchingDQN("MlpPolicy", env, policy_kwargs={**base, "crowd": no_book})
    with pytest.raises(UsageError, match="crowd open=0 must be true or false"):
        BranchingDQN(
            "MlpPolicy", env, policy_kwargs={**base, "crowd": {**base["crowd"], "open": 0}}
        )
    with pytest.raises(UsageError, match="playbook_open"):
        TrainConfig(playbook_open="yes")


def test_the_open_book_keeps_the_model_unless_a_toss_landed_more_often(playbook_model, tmp_path):
    model, _ = playbook_model
    path = str(tmp_path / "model.zip")
    model.save(path)
    assert OPEN_ROUNDS == LONG_ROUNDS
    kwargs = {"object_name": "O1", "arm": "hand"}
    book, log = build_open_book(path, kwargs, 5, rounds=[(2, 1)], candidates=2)
    log = pd.DataFrame(log, columns=list(LOG_COLUMNS))
    # One halving per slot, in its walls' C-pattern alone, the model first in every scene.
    assert (
        len(log.groupby(["row", "col"])) == 20
        and log.groupby(["row", "col"]).cpattern.nunique().eq(1).all()
    )
    names = log.groupby(["row", "col"]).cpattern.first()
    assert names[(1, 2)] == "C1F1M0" and names[(0, 2)] == "C2F2M0" and names[(3, 4)] == "C3F3M0"
    first = log.groupby(["row", "col"]).head(1)
    assert (first["action"] == MODEL).all() and (first["tosses"] == 2).all()
    for (row, col), rows in log.groupby(["row", "col"]):
        chosen = rows[rows["chosen"]].iloc[0]
        if chosen["action"] == MODEL:
            assert (book[row * 5 + col] == -1).all()
            assert rows["landed"].max() == rows.iloc[0]["landed"]  # kept on a tie
        else:
            assert chosen["landed"] > rows.iloc[0]["landed"]
            bins = np.array(chosen["action"].split(), dtype=int) - model.q_net.action_start.numpy()
            np.testing.assert_array_equal(book[row * 5 + col], bins)
    with pytest.raises(UsageError, match="candidates=0"):
        build_open_book(path, kwargs, 5, candidates=0)


def test_playbook_needs_the_crowd_stage():
    with pytest.raises(UsageError, match="crowd_playbook=true"):
        TrainConfig(crowd_playbook=True, crowd_episodes=0)
    with pytest.raises(UsageError, match="crowd_playbook=true"):
        TrainConfig(crowd_playbook=True, crowd_pick="touch", crowd_touch=True)


def test_by_default_every_crowd_stage_that_trains_the_ranker_builds_a_playbook():
    assert TrainConfig().crowd_playbook is None and TrainConfig().playbook
    assert TrainConfig(episodes=20).playbook  # 4 crowd episodes
    assert not TrainConfig(crowd_playbook=False).playbook
    # No crowd stage, or no ranker to build on: none, and no error.
    assert not TrainConfig(crowd_episodes=0).playbook
    assert not TrainConfig(paper_state=True).playbook
    assert not TrainConfig(head="critic").playbook
    assert not TrainConfig(crowd_touch=True, crowd_pick="touch").playbook


def test_a_shorter_crowd_stage_builds_a_proportionally_smaller_playbook():
    # The protocol's 200 crowd episodes of 30 tosses, and more: the full halving.
    assert scaled(6000) == (32, ROUNDS) == (32, ((2, 8), (8, 3), (16, 1)))
    assert scaled(60_000) == scaled(6000)
    # Half: 16 candidates, 1 / 4 / 8 scenes (the same candidates kept).
    assert scaled(3000) == (16, ((1, 8), (4, 3), (8, 1)))
    # README's first command, 4 crowd episodes: a share of 0.02 rounds every size down to
    # its floor, two candidates and one scene a round.
    assert scaled(120) == (2, ((1, 8), (1, 3), (1, 1)))
    assert scaled(0) == (2, ((1, 8), (1, 3), (1, 1)))
    # The longer last round scales the same way: 48 scenes in full, 24 at half, 1 at least.
    assert scaled(6000, LONG_ROUNDS) == (32, ((4, 8), (8, 3), (48, 1)))
    assert scaled(3000, LONG_ROUNDS) == (16, ((2, 8), (4, 3), (24, 1)))
    assert scaled(120, LONG_ROUNDS) == scaled(120)
    # The open book scales by the main stage's tosses: full at the protocol's 30,000, and the
    # README's first command (20 main episodes) at its floor.
    assert scaled(30_000, OPEN_ROUNDS, OPEN_FULL_AT) == (32, LONG_ROUNDS)
    assert scaled(15_000, OPEN_ROUNDS, OPEN_FULL_AT) == (16, ((2, 8), (4, 3), (24, 1)))
    assert scaled(600, OPEN_ROUNDS, OPEN_FULL_AT) == (2, ((1, 8), (1, 3), (1, 1)))


def test_playbook_rounds_are_checked_saved_and_need_a_playbook(tmp_path):
    config = TrainConfig(playbook_rounds=[[4, 8], [8, 3], [48, 1]])
    assert config.playbook_rounds == LONG_ROUNDS
    config.save(tmp_path / "config.json")
    assert TrainConfig.load(tmp_path / "config.json") == config
    assert TrainConfig().playbook_rounds is None  # ROUNDS
    for bad in ([[4, 8]], [[0, 1]], [[4, 1.5]], [], "4,1", [[4, 8, 1]], [[True, 1]]):
        with pytest.raises(UsageError, match=r"playbook_rounds=.* must be null or \[\["):
            TrainConfig(playbook_rounds=bad)
    with pytest.raises(UsageError, match="builds no playbook"):
        TrainConfig(playbook_rounds=[[2, 1]], crowd_playbook=False)
    with pytest.raises(UsageError, match="builds no playbook"):
        TrainConfig(playbook_rounds=[[2, 1]], crowd_episodes=0)


@pytest.mark.slow
def test_training_builds_the_playbook_and_it_does_not_depend_on_the_workers(tmp_path):
    # The run's budget as test_train's TINY, with two workers.
    tiny = {"episodes": 2, "prior_episodes": 1, "episode_length": 10, "learning_starts": 5}
    config = TrainConfig(
        **tiny, checkpoint_every=0, crowd_playbook=True, n_envs=2, playbook_rounds=[[1, 2], [1, 1]]
    )
    model = train(config, tmp_path, progress_bar=False)
    book = model.q_net.playbook.numpy().reshape(4, 5, 5, 6)
    log = pd.read_csv(tmp_path / "playbook.csv")
    assert log.groupby(["row", "col", "cpattern"])["chosen"].sum().eq(1).all()
    assert len(log.groupby(["row", "col", "cpattern"])) == 82
    # Where the model itself was kept the entry is empty; else the chosen toss. An inner slot
    # has an entry for none (boxes at its corners) to four boxes beside it, a corner for none
    # to two.
    chosen = log[log["chosen"] & (log["row"] == 1) & (log["col"] == 2)]
    assert len(chosen) == 5
    assert {tuple(map(int, a.split())) for a in chosen["action"] if a != "model"} == {
        tuple(book[1, 2, n]) for n in range(5) if (book[1, 2, n] >= 0).all()
    }
    assert (book[0, 0, 3:] == -1).all()
    # The halving kept the candidate that landed most often in the last round it was in, in
    # the run's two rounds of one scene each: two tosses for the winner, one or two for others.
    assert (chosen["tosses"] == 2).all() and log["tosses"].max() == 2
    # Its tosses are timed, and no more than the time budget reckons with.
    timings = pd.read_csv(tmp_path / "timings.csv").set_index("part")
    assert timings.index.tolist() == ["prior", "main", "open_book", "crowd", "playbook"]
    assert timings.loc["playbook", "tosses"] == log["tosses"].sum()
    assert log["tosses"].sum() <= most_tosses(10, ((1, 2), (1, 1)))
    # One worker builds what two build (a short halving, to keep the test short).
    kwargs = {"object_name": "O1", "arm": "hand"}
    path = str(tmp_path / "model.zip")
    one, _ = build_playbook(path, kwargs, config.seed, n_jobs=1, rounds=[(1, 1)])
    two, _ = build_playbook(path, kwargs, config.seed, n_jobs=2, rounds=[(1, 1)])
    np.testing.assert_array_equal(one, two)
    # The open container's entries were built after the main stage, with the same rounds, and
    # the crowd stage's model kept them.
    opened = pd.read_csv(tmp_path / "open_book.csv")
    assert len(opened.groupby(["row", "col"])) == 20 and opened["tosses"].max() == 2
    for _, row in opened[opened["chosen"] & (opened["action"] != MODEL)].iterrows():
        bins = np.array(row["action"].split(), dtype=int) - model.q_net.action_start.numpy()
        np.testing.assert_array_equal(model.q_net.open_book[row["row"] * 5 + row["col"]], bins)
    for _, row in opened[opened["chosen"] & (opened["action"] == MODEL)].iterrows():
        assert (model.q_net.open_book[row["row"] * 5 + row["col"]] == -1).all()


def test_the_candidates_add_steep_lobs_onto_the_slot(playbook_model, tmp_path):
    from sb3_toss.envs.ballistic import steep_lobs
    from sb3_toss.envs.robot import plane_distance
    from sb3_toss.envs.scene import ARM_BASE_XY, World
    from sb3_toss.envs.toss import swing_is_clear
    from sb3_toss.envs.toss_env import action_to_angles, middle_grasp

    model, _ = playbook_model
    path = str(tmp_path / "model.zip")
    model.save(path)
    kwargs = {"object_name": "O1", "arm": "hand"}
    _, plain = build_playbook(path, kwargs, 5, rounds=[(1, 1)], candidates=1)
    _, with_lobs = build_playbook(path, kwargs, 5, rounds=[(1, 1)], candidates=1, lobs=2)
    by_combination = pd.DataFrame(with_lobs).groupby([0, 1, 2])[3].apply(list)
    own = pd.DataFrame(plain).groupby([0, 1, 2])[3].apply(list)
    assert (own.map(len) == 1).all()
    world = World(O1, arm="hand")
    grid, grasp = world.grid, middle_grasp(O1)
    filtered = 0
    for (row, col, name), actions in by_combination.items():
        # The model's own toss first, then the slot's two steepest aimed lobs that the
        # keep-out check lets run with boxes in every other slot, once each.
        distance = plane_distance(grid.slot_center(row, col), ARM_BASE_XY)
        seed = int(np.random.SeedSequence([5, row, col]).generate_state(1)[0])
        others = {(r, c) for r in range(grid.rows) for c in range(grid.cols)} - {(row, col)}

        def clear(a, slot=(row, col), others=others):
            return swing_is_clear(world, slot, grasp, *action_to_angles(a), others)

        steepest = steep_lobs(distance, 2, seed)
        chosen = steep_lobs(distance, 2, seed, clear=clear)
        assert len(chosen) == 2 and all(clear(a) for a in chosen)
        filtered += not all(clear(a) for a in steepest)
        lobs = [" ".join(map(str, a)) for a in chosen]
        assert actions == list(dict.fromkeys([*own[(row, col, name)], *lobs]))
    world.close()
    # Some slots' two steepest lobs would bring the arm into the container.
    assert filtered > 0
    with pytest.raises(UsageError, match="lobs=-1"):
        build_playbook(path, kwargs, 5, lobs=-1)
    config = TrainConfig(playbook_lobs=False)
    assert TrainConfig().playbook_lobs and not config.playbook_lobs
    with pytest.raises(UsageError, match="playbook_lobs"):
        TrainConfig(playbook_lobs=1)


def test_the_candidates_are_the_critics_own_unless_ranked(playbook_model, tmp_path):
    from sb3_toss.envs import playbook as pb

    model, _ = playbook_model
    path = str(tmp_path / "model.zip")
    with th.no_grad():
        model.q_net.playbook.fill_(-1)
        for net in (model.q_net, model.q_net_target):
            net.crowd_ready.fill_(True)  # as after a crowd stage: the ranker acts among boxes
    model.save(path)
    slot, name, seed, n = (1, 2), "C3F1M2", 5, 6
    kwargs = pb.scene_kwargs({"object_name": "O1", "arm": "hand"}, episode_length=n + 2)

    def tosses(ready: bool) -> list[tuple[int, ...]]:
        # model_candidates' scenes, tossed by the saved model with its ranker on or off.
        loaded = load_toss_model(path)
        for net in (loaded.q_net, loaded.q_net_target):
            net.crowd_ready.fill_(ready)
        env = TossEnv(**kwargs)
        index = [p.name for p in pb.ALL_CPATTERNS].index(name)
        env.reset(seed=int(np.random.SeedSequence([seed, *slot, index]).generate_state(1)[0]))
        out = []
        for _ in range(n):
            obs, _ = env.reset(options={"slot": slot, "cpattern": name})
            out.append(tuple(int(v) for v in loaded.predict(obs, deterministic=True)[0]))
        env.close()
        return list(dict.fromkeys(out))

    found = {}
    for ranked in (False, True):
        pb.init_worker(path, kwargs, ranked)
        try:
            found[ranked] = pb.model_candidates(slot, name, seed, n)
            # The worker's model still acts with its ranker (its own choice competes so).
            assert bool(pb._WORKER["model"].q_net.crowd_ready)
        finally:
            pb._close()
    assert found[False] == tosses(False)
    assert found[True] == tosses(True)
    # The untrained ranker picks other tosses among the critic's best than the critic does.
    assert found[False] != found[True]
    assert TrainConfig().playbook_ranked and not TrainConfig(playbook_ranked=False).playbook_ranked
    with pytest.raises(UsageError, match="playbook_ranked"):
        TrainConfig(playbook_ranked="no")
