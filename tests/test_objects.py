"""Object catalogue, masses, nearest trained object, custom sizes."""

import numpy as np
import pytest

from sb3_toss.objects import (
    TRAINED,
    UNKNOWN,
    BoxObject,
    custom_object,
    get_object,
    nearest_trained,
)


@pytest.mark.parametrize(
    ("name", "mm"),
    [
        ("O1", (116, 49, 135)),
        ("O2", (65, 30, 93)),
        ("O3", (133, 88, 120)),
        ("U1", (94, 59, 157)),
        ("U2", (75, 43, 75)),
        ("U3", (200, 100, 103)),
    ],
)
def test_catalogue_sizes(name, mm):
    obj = get_object(name)
    assert obj.name == name
    assert obj.size == pytest.approx(tuple(v / 1000 for v in mm))
    assert obj.half_extents == pytest.approx(tuple(v / 2000 for v in mm))


def test_names():
    assert TRAINED == ("O1", "O2", "O3")
    assert UNKNOWN == ("U1", "U2", "U3")
    assert get_object("o2").name == "O2"


def test_mass():
    # 0.116 * 0.049 * 0.135 m^3 * 400 kg/m^3
    assert get_object("O1").mass == pytest.approx(0.306936)
    assert BoxObject("b", 0.1, 0.1, 0.1, density=1000).mass == pytest.approx(1.0)


@pytest.mark.parametrize(("unknown", "trained"), [("U1", "O1"), ("U2", "O2"), ("U3", "O3")])
def test_nearest_trained(unknown, trained):
    assert nearest_trained(get_object(unknown)) == trained


def test_nearest_trained_is_itself_and_respects_category_and_list():
    assert nearest_trained(get_object("O3")) == "O3"
    # U1 vs O3: 39^2 + 29^2 + 37^2 = 3731 < vs O2: 5778, so without O1 it is O3
    assert nearest_trained(get_object("U1"), trained=("O2", "O3")) == "O3"
    with pytest.raises(ValueError, match="no trained object of category 'can'"):
        nearest_trained(custom_object(60, 60, 120, category="can"))


def test_custom_object():
    obj = custom_object(100, 50, 120)
    assert obj.size == pytest.approx((0.1, 0.05, 0.12))
    assert obj.name == "custom_100x50x120"
    assert custom_object(100, 50, 120, name="mine").name == "mine"
    # 110 x 50 x 130 is closest to O1 (36 + 1 + 25 mm^2)
    assert nearest_trained(custom_object(110, 50, 130)) == "O1"


def test_bad_names_and_sizes():
    with pytest.raises(
        ValueError, match=r"unknown object 'O7': expected one of O1, O2, O3, U1, U2, U3"
    ):
        get_object("O7")
    with pytest.raises(ValueError, match=r"depth_mm=-5 must be positive"):
        custom_object(100, -5, 100)
    with pytest.raises(ValueError, match=r"width_mm=0 must be positive"):
        custom_object(0, 50, 100)
    with pytest.raises(ValueError, match=r"height_mm=600 is outside the supported 60-200 mm"):
        custom_object(100, 50, 600)
    with pytest.raises(ValueError, match=r"height=0\.0 m of 'b' must be positive"):
        BoxObject("b", 0.1, 0.1, 0.0)
    with pytest.raises(ValueError, match=r"width=116000 mm of 'b' is outside .* millimetres"):
        BoxObject("b", 116, 0.1, 0.1)
    with pytest.raises(ValueError, match=r"depth=nan must be finite"):
        BoxObject("b", 0.1, float("nan"), 0.1)
    with pytest.raises(ValueError, match=r"density=0\.0 kg/m\^3 of 'b' must be positive"):
        BoxObject("b", 0.1, 0.1, 0.1, density=0)


@pytest.mark.parametrize(
    "size, bad",
    [
        ((100, 50, 50), "height_mm=50"),  # no range of grasp heights: NaN observations
        ((100, 50, 59.9), "height_mm=59.9"),
        ((100, 50, 200.1), "height_mm=200.1"),
        ((100, 7, 60), "depth_mm=7"),  # the commanded opening would be negative
        ((100, 300, 60), "depth_mm=300"),  # wider than the 140 mm stroke
        ((100, 130.5, 60), "depth_mm=130.5"),
        ((19, 50, 100), "width_mm=19"),
        ((201, 50, 100), "width_mm=201"),
    ],
)
def test_sizes_outside_the_supported_limits_are_refused(size, bad):
    with pytest.raises(ValueError, match=rf"{bad} is outside the supported"):
        custom_object(*size)


@pytest.mark.parametrize("size", [(20, 20, 60), (200, 130, 200), (20, 130, 60)])
def test_sizes_at_the_limits_give_finite_observations(size):
    from sb3_toss.envs.toss_env import TossEnv

    env = TossEnv(size_mm=size)
    obs, _ = env.reset(seed=0)
    assert np.all(np.isfinite(obs)) and np.all(np.abs(obs) <= 1.0)
    obs, reward, *_ = env.step(env.action_space.sample())
    assert np.all(np.isfinite(obs)) and np.isfinite(reward)
    env.close()
