"""Outcome records: the one currency between the simulator and everything above it."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class TossOutcome:
    """Everything measured about one toss (or one placement) in the simulator.

    Distances are metres, angles degrees, times simulated seconds. ``d_x`` and ``d_y`` are
    absolute landing errors in the target slot's frame (X = toss direction, Y = lateral);
    the signed errors are kept beside them.

    :param released: release success (the box left the gripper and travelled forward)
    :param d_x: landing error along the toss direction, absolute
    :param d_y: lateral landing error, absolute
    :param d_z: landing height of the box's lowest point
    :param theta_roll: rotation accumulated about the box's tumbling axis from release to landing
    :param theta_yaw: rotation accumulated about the vertical from release to landing
    :param dx_signed: signed landing error along X (positive: too far)
    :param dy_signed: signed lateral landing error
    :param neighbour_contacts: number of distinct neighbouring boxes the box touched
    :param wall_contacts: number of distinct container walls the box touched
    :param neighbour_push: largest horizontal displacement of a neighbouring box
    :param finger_contact: the box touched a finger after release (the gripper opened too little)
    :param motion_time: arm motion time of the whole task (pick to end), simulated seconds
    :param in_slot: the box rests upright inside its target slot's footprint
    :param fits: in slot, and no part of the box reaches a box standing at the centre of a
        neighbouring slot (it would have landed so among boxes)
    :param success: in slot, and no box that stood in the container was moved more than its
        slot's clearance (``envs.toss.IN_PLACE_TOLERANCE``): what every success rate counts
    :param failure: short reason for a release failure, empty on success
    :param mode: ``"PT"`` for a toss, ``"PP"`` for a placement
    """

    released: bool
    d_x: float
    d_y: float
    d_z: float
    theta_roll: float
    theta_yaw: float
    dx_signed: float = 0.0
    dy_signed: float = 0.0
    neighbour_contacts: int = 0
    wall_contacts: int = 0
    neighbour_push: float = 0.0
    finger_contact: bool = False
    motion_time: float = 0.0
    in_slot: bool = False
    fits: bool = False
    success: bool = False
    failure: str = ""
    mode: str = "PT"
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def distance(self) -> float:
        """Horizontal distance of the landed box from its target (m)."""
        return math.hypot(self.d_x, self.d_y)

    def as_info(self) -> dict[str, Any]:
        """Flat dict for ``info`` and CSV rows (``extra`` keys are merged in)."""
        # Shallow: every field is a scalar but ``extra``, a flat dict of scalars.
        info = dict(self.__dict__)
        info.update(info.pop("extra"))
        info["distance"] = self.distance
        return info
