"""Box objects: the paper's trained and unknown boxes, custom sizes, nearest trained model.

Sizes are stored in metres (the simulator's unit); the catalogue and :func:`custom_object`
take millimetres because that is how the paper and a user measure a box.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence
from dataclasses import dataclass

from sb3_toss.errors import UsageError

#: The box sides the world supports, (low, high) in mm, and why:
#: - depth, the side the fingers close on: the grasp commands an opening from 8 mm below the
#:   depth to just above it, inside the 2F-140's 140 mm stroke, with room to hold;
#: - height: grasps are drawn 25 mm to half the height below the top, so a box must be
#:   taller than 50 mm to have a range of them (60 mm gives 25-30 mm);
#: - width, along the toss: the 4 rows of slots must lie within a toss's reach from the arm
#:   (the farthest slot centre of a 200 mm box is 1.03 m from the base).
#: The catalogue spans 65-200 x 30-100 x 75-157 mm.
SIZE_LIMITS_MM: dict[str, tuple[float, float]] = {
    "width": (20.0, 200.0),
    "depth": (20.0, 130.0),
    "height": (60.0, 200.0),
}

# Width x depth x height [mm], paper Sec. IV and V (docs/design.md, section 2).
_CATALOGUE_MM: dict[str, tuple[float, float, float]] = {
    "O1": (116.0, 49.0, 135.0),
    "O2": (65.0, 30.0, 93.0),
    "O3": (133.0, 88.0, 120.0),
    "U1": (94.0, 59.0, 157.0),
    "U2": (75.0, 43.0, 75.0),
    "U3": (200.0, 100.0, 103.0),
}

TRAINED = ("O1", "O2", "O3")
UNKNOWN = ("U1", "U2", "U3")
OBJECT_NAMES = TRAINED + UNKNOWN


def _check_number(value: float, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise UsageError(f"{name}={value!r} must be a number")
    if not math.isfinite(value):
        raise UsageError(f"{name}={value} must be finite")
    return float(value)


@dataclass(frozen=True)
class BoxObject:
    """A rectangular box, sides in metres.

    :param name: label used in logs and on the command line
    :param width: horizontal side along the toss direction in its slot (m)
    :param depth: horizontal side across the width, the one the fingers close on (m)
    :param height: vertical side (m)
    :param category: object category; a model is only shared within one category
    :param density: kg/m^3 (400 is a filled cardboard box)
    """

    name: str
    width: float
    depth: float
    height: float
    category: str = "box"
    density: float = 400.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name.strip():
            raise UsageError(f"object name {self.name!r} must be a non-empty string")
        if not isinstance(self.category, str) or not self.category.strip():
            raise UsageError(
                f"category {self.category!r} of {self.name!r} must be a non-empty string"
            )
        for side in ("width", "depth", "height"):
            value = _check_number(getattr(self, side), side)
            if value <= 0.0:
                raise UsageError(f"{side}={value} m of {self.name!r} must be positive")
            low, high = SIZE_LIMITS_MM[side]
            if not low <= value * 1000.0 <= high:
                hint = " (sides are in metres: millimetres given?)" if value > 1.0 else ""
                raise UsageError(
                    f"{side}={value * 1000.0:g} mm of {self.name!r} is outside the supported "
                    f"{low:g}-{high:g} mm{hint}"
                )
            object.__setattr__(self, side, value)
        density = _check_number(self.density, "density")
        if density <= 0.0:
            raise UsageError(f"density={density} kg/m^3 of {self.name!r} must be positive")
        object.__setattr__(self, "density", density)

    @property
    def size(self) -> tuple[float, float, float]:
        """``(width, depth, height)`` in metres."""
        return (self.width, self.depth, self.height)

    @property
    def size_mm(self) -> tuple[float, float, float]:
        """``(width, depth, height)`` in millimetres."""
        return (self.width * 1000.0, self.depth * 1000.0, self.height * 1000.0)

    @property
    def half_extents(self) -> tuple[float, float, float]:
        """Half sides in metres (what a box collision shape takes)."""
        return (self.width / 2.0, self.depth / 2.0, self.height / 2.0)

    @property
    def volume(self) -> float:
        """Volume in m^3."""
        return self.width * self.depth * self.height

    @property
    def mass(self) -> float:
        """Mass in kg (uniform density)."""
        return self.density * self.volume


def get_object(name: str) -> BoxObject:
    """One of the paper's six boxes by name (``O1``-``O3`` trained, ``U1``-``U3`` unknown).

    :param name: object name, case-insensitive
    """
    key = name.strip().upper() if isinstance(name, str) else name
    if key not in _CATALOGUE_MM:
        raise UsageError(f"unknown object {name!r}: expected one of {', '.join(OBJECT_NAMES)}")
    width, depth, height = (side / 1000.0 for side in _CATALOGUE_MM[key])
    return BoxObject(key, width, depth, height)


def custom_object(
    width_mm: float,
    depth_mm: float,
    height_mm: float,
    name: str | None = None,
    category: str = "box",
    density: float = 400.0,
) -> BoxObject:
    """A box of any size, given in millimetres like the catalogue.

    :param width_mm: width (mm)
    :param depth_mm: depth (mm)
    :param height_mm: height (mm)
    :param name: label; ``"custom_WxDxH"`` by default
    :param category: object category
    :param density: kg/m^3
    """
    sides = {"width_mm": width_mm, "depth_mm": depth_mm, "height_mm": height_mm}
    for side, value in sides.items():
        value = _check_number(value, side)
        if value <= 0.0:
            raise UsageError(f"{side}={value:g} must be positive")
        low, high = SIZE_LIMITS_MM[side.removesuffix("_mm")]
        if not low <= value <= high:
            raise UsageError(f"{side}={value:g} is outside the supported {low:g}-{high:g} mm")
        sides[side] = value
    if name is None:
        name = "custom_{:g}x{:g}x{:g}".format(*sides.values())
    return BoxObject(
        name,
        sides["width_mm"] / 1000.0,
        sides["depth_mm"] / 1000.0,
        sides["height_mm"] / 1000.0,
        category=category,
        density=density,
    )


def nearest_trained(obj: BoxObject, trained: Sequence[str] = TRAINED) -> str:
    """Name of the trained object whose model ``obj`` should use (Chen et al. 2022).

    Among the trained objects of the same category, the one with the smallest sum of squared
    differences of width, depth and height; a tie goes to the first in ``trained``.

    :param obj: the object to be tossed
    :param trained: names of the objects that have a model
    """
    if not trained:
        raise UsageError("no trained objects given")
    candidates = [get_object(name) for name in trained]
    same = [c for c in candidates if c.category == obj.category]
    if not same:
        raise UsageError(
            f"no trained object of category {obj.category!r} among {', '.join(trained)}"
        )
    # min() keeps the first of equal keys, which gives the documented tie rule.
    best = min(same, key=lambda c: sum((a - b) ** 2 for a, b in zip(c.size, obj.size, strict=True)))
    return best.name
