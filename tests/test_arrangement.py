"""The Task Determinator's simulations: the environment set, one simulation per
(environment, mode, seed), the PT executor's model choice, the arrangement run."""

import math

import numpy as np
import pytest

from sb3_toss.determinator import best_policy
from sb3_toss.envs.arrangement import (
    MODES,
    EvalEnvironment,
    Simulator,
    Tosser,
    arrangement_trial,
    evaluate_policy_patterns,
    evaluation_set,
)
from sb3_toss.envs.scene import Grid
from sb3_toss.envs.toss_env import ACTION_NVEC
from sb3_toss.objects import get_object
from sb3_toss.outcome import TossOutcome
from sb3_toss.patterns import (
    ALL_CPATTERNS,
    classify_slot,
    paper_table,
    parse_cpattern,
    policy_patterns,
    rank_cpatterns,
)

O1 = get_object("O1")


class FakeModel:
    """Any object with Toss-v0's spaces is a toss model; this one always picks the middle."""

    def __init__(self, n_obs: int = 6) -> None:
        from gymnasium import spaces

        self.action_space = spaces.MultiDiscrete(ACTION_NVEC)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(n_obs,), dtype=np.float32)
        self.calls = []

    def predict(self, obs, deterministic=True):
        self.calls.append(np.asarray(obs))
        return np.array([n // 2 for n in ACTION_NVEC]), None


class CountingSimulator:
    """Stands in for the physics: PT lands in slot exactly for the C-patterns the paper's
    Table I rates at least 43%, PP always; counts every simulation."""

    def __init__(self) -> None:
        self.count = 0
        self.keys = []
        rates = paper_table()
        self.good = {p for p, r in rates.items() if r is not None and r >= 43}

    def __call__(self, env: EvalEnvironment, mode: str, seed: int) -> TossOutcome:
        self.count += 1
        self.keys.append((env.env_id, mode, seed))
        ok = mode == "PP" or env.cpattern in self.good
        time = 10.0 if mode == "PP" else 6.0
        return TossOutcome(
            True, 0.0, 0.0, 0.3, 0.0, 0.0, motion_time=time, in_slot=ok, success=ok, mode=mode
        )


def test_evaluation_set_has_4_distinct_environments_per_cpattern():
    envs = evaluation_set(O1)
    assert len(envs) == 48
    assert [e.env_id for e in envs] == list(range(48))
    for pattern in ALL_CPATTERNS:
        mine = [e for e in envs if e.cpattern == pattern]
        assert len(mine) == 4
        assert len({(e.occupancy.tobytes(), e.slot) for e in mine}) == 4
        for e in mine:
            assert not e.occupancy[e.slot]
            assert classify_slot(e.occupancy, *e.slot) == pattern
    # Fixed: drawn again it is the same set.
    again = evaluation_set(O1)
    assert all(
        (a.occupancy == b.occupancy).all() and a.slot == b.slot and a.grasp == b.grasp
        for a, b in zip(envs, again, strict=True)
    )
    # Seed 0 is the environment's own grasp, other seeds draw others.
    assert envs[0].grasp_for(O1, 0) == envs[0].grasp
    assert envs[0].grasp_for(O1, 1) != envs[0].grasp


@pytest.mark.parametrize("seeds", [1, 3])
def test_evaluator_simulates_each_environment_mode_seed_once(seeds):
    envs = evaluation_set(O1)
    policies = policy_patterns(rank_cpatterns(paper_table()))
    assert len(policies) == 10
    sim = CountingSimulator()
    tasks, outcomes, scores = evaluate_policy_patterns(
        "O1", envs, list(range(seeds)), policies, 0.061, {"O1": sim}
    )
    assert sim.count == 48 * 2 * seeds == len(tasks) == len(outcomes)
    assert len(set(sim.keys)) == sim.count
    assert {m for _, m, _ in sim.keys} == set(MODES)
    assert len(scores) == 10


def test_p6_of_the_paper_table_drives_the_evaluator():
    """With tosses that succeed exactly where the paper's rate is >= 43% and a failed toss
    charged its retry, the determinator picks P6, which tosses exactly those patterns."""
    envs = evaluation_set(O1)
    policies = policy_patterns(rank_cpatterns(paper_table()))
    p6 = policies[6]
    expected = {
        parse_cpattern(n)
        for n in (
            "C1F1M0",
            "C2F2M0",
            "C3F3M0",
            "C3F2M1",
            "C2F1M1",
            "C4F3M1",
            "C4F2M2",
            "C3F1M2",
            "C5F2M3",
        )
    }
    assert p6 == expected
    sim = CountingSimulator()
    _, _, scores = evaluate_policy_patterns(
        "O1", envs, [0], policies, 0.061, {"O1": sim}, retry_failed=True
    )
    best = best_policy(scores)
    assert best.name == "P6"
    assert scores[6].f1 == pytest.approx(1.0)
    assert scores[6].f2 == pytest.approx(len([e for e in envs if e.cpattern in p6]) / 48)
    # Without the retry every toss is free: all-PT cannot lose (see environment_outcomes).
    _, _, plain = evaluate_policy_patterns("O1", envs, [0], policies, 0.061, {"O1": sim})
    assert best_policy(plain).total == pytest.approx(plain[-1].total)


def test_tosser_uses_the_nearest_trained_model_for_unknown_objects():
    models = {"O1": FakeModel(), "O2": FakeModel(), "O3": FakeModel()}
    tosser = Tosser(models)
    assert tosser.model_for(get_object("U1"))[0] == "O1"
    assert tosser.model_for(get_object("U2"))[0] == "O2"
    assert tosser.model_for(get_object("U3"))[0] == "O3"
    assert tosser.model_for(get_object("O2"))[0] == "O2"
    only_o1 = Tosser({"O1": models["O1"]})
    assert only_o1.model_for(get_object("U3"))[0] == "O1"


def test_tosser_codes_an_unknown_box_slot_in_the_trained_box_container():
    """U3 (200 mm wide) tosses with O3's model (133 mm): the model reads the target where it
    is in O3's container, not in U3's, whose slots are much further apart."""
    model = FakeModel()
    tosser = Tosser({"O3": model})
    u3 = get_object("U3")
    grasp = evaluation_set(u3)[0].grasp
    tosser.angles(u3, Grid(u3), (3, 4), grasp)
    # U3's slot (3, 4): centre x = 0.28 + 3.5 * 0.212 = 1.022 m, y = 2 * 0.112 = 0.224 m.
    # O3's container: x from 0.28 over 4 * 0.145 = 0.58 m, y over 5 * 0.100 = 0.50 m.
    x, y = model.calls[0][-2:]
    assert x == pytest.approx(2 * (1.022 - 0.28) / 0.58 - 1, abs=1e-5)  # 1.5586: beyond O3's
    assert y == pytest.approx(2 * (0.224 + 0.25) / 0.50 - 1, abs=1e-5)
    # The trained box itself reads its own container: slot (3, 4) is at (0.75, 0.8).
    tosser.angles(get_object("O3"), Grid(get_object("O3")), (3, 4), grasp)
    assert model.calls[1][-2:] == pytest.approx([0.75, 0.8], abs=1e-6)


def test_tosser_rejects_a_model_of_another_action_space():
    from gymnasium import spaces

    bad = FakeModel()
    bad.action_space = spaces.MultiDiscrete([3, 3])
    with pytest.raises(ValueError, match="MultiDiscrete"):
        Tosser({"O1": bad})
    bad = FakeModel(n_obs=5)
    with pytest.raises(ValueError, match="observation"):
        Tosser({"O1": bad})


def test_pt_executor_asks_the_model_with_the_target_slot():
    model = FakeModel()
    sim = Simulator(O1, Tosser({"O1": model}))
    try:
        env = evaluation_set(O1)[0]
        out = sim(env, "PT", 0)
        assert out.mode == "PT" and sim.count == 1
        assert len(model.calls) == 1 and model.calls[0].shape == (6,)
        out = sim(env, "PP", 0)
        assert out.mode == "PP" and sim.count == 2 and len(model.calls) == 1
        assert out.in_slot and out.motion_time > 0
    finally:
        sim.close()


def test_pt_executor_shows_a_model_that_observes_neighbours_the_cells_around_the_slot():
    from sb3_toss.envs.toss_env import neighbourhood_code

    model = FakeModel(n_obs=14)
    sim = Simulator(O1, Tosser({"O1": model}))
    try:
        env = evaluation_set(O1)[5]
        sim(env, "PT", 0)
        (obs,) = model.calls
        np.testing.assert_array_equal(obs[4:12], neighbourhood_code(env.occupancy, env.slot))
        assert obs[4:12].max() == 1.0  # a box beside the slot, seen
    finally:
        sim.close()
    grasp = env.grasp_for(O1, 0)
    with pytest.raises(ValueError, match="observes the neighbours: give the occupancy"):
        Tosser({"O1": model}).angles(O1, Grid(O1), env.slot, grasp)


def test_arrangement_trial_fills_the_grid_and_c_patterns_change():
    sim = Simulator(O1, Tosser({"O1": FakeModel()}))
    try:
        rows = arrangement_trial(sim, frozenset(), seed=0, trial=0)  # all PP
    finally:
        sim.close()
    assert len(rows) == 8
    assert len({r["slot"] for r in rows}) == 8
    assert all(r["mode"] == "PP" for r in rows)
    assert all(r["perception_ok"] for r in rows)
    assert sum(r["success"] for r in rows) >= 7
    assert all(math.isfinite(r["motion_time"]) and r["motion_time"] > 0 for r in rows)
    # The last box goes into a slot whose four sides are all taken (walls or boxes).
    last = parse_cpattern(rows[-1]["cpattern"])
    assert last.n_contacts == 5
