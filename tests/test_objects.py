"""Object catalogue, masses, nearest trained object, custom sizes."""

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
    with pytest.raises(ValueError, match=r"height_mm=600 exceeds 500 mm"):
        custom_object(100, 50, 600)
    with pytest.raises(ValueError, match=r"height=0\.0 m of 'b' must be positive"):
        BoxObject("b", 0.1, 0.1, 0.0)
    with pytest.raises(ValueError, match=r"width=116\.0 m of 'b' exceeds 0\.5 m"):
        BoxObject("b", 116, 0.1, 0.1)
    with pytest.raises(ValueError, match=r"depth=nan must be finite"):
        BoxObject("b", 0.1, float("nan"), 0.1)
    with pytest.raises(ValueError, match=r"density=0\.0 kg/m\^3 of 'b' must be positive"):
        BoxObject("b", 0.1, 0.1, 0.1, density=0)
