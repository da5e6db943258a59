"""Arm geometry as a frozen value (layer: hardware, pure math).

Conventions (written once, used everywhere; see shared/design/STIFFNESS.md):

- The base frame has its origin at the common axis of both motors, X to the right, Y forward.
- ``theta1`` is the angle of link 1 measured from +X, counter-clockwise positive.
- ``theta2`` is the **absolute** angle of link 2 measured from +Y, counter-clockwise positive
  (link 2 is driven by motor 2 through a parallelogram four-bar, so its angle does not depend
  on theta1).
- The zero pose (0, 0) has link 1 along +X and link 2 along +Y: the links are perpendicular.
- Motor-angle <-> joint-angle sign and offset live in the hardware calibration config, not here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ArmGeometry:
    """Link lengths, four-bar offset and joint limits of the planar arm, all SI.

    Attributes:
        l1_m: length of link 1 (shoulder to elbow), metres.
        l2_m: length of link 2 (elbow to endpoint), metres.
        fourbar_offset_rad: angle between the four-bar's input link and -Y at the zero pose.
        q_min_rad: lower joint limits (theta1, theta2), radians.
        q_max_rad: upper joint limits (theta1, theta2), radians.
        input_link_m: length of the four-bar's input link (drawing only), metres.
    """

    l1_m: float = 0.275
    l2_m: float = 0.240
    fourbar_offset_rad: float = math.radians(18.0)
    q_min_rad: tuple[float, float] = (math.radians(-30.0), math.radians(-30.0))
    q_max_rad: tuple[float, float] = (math.radians(90.0), math.radians(90.0))
    input_link_m: float = 0.060

    def __post_init__(self) -> None:
        for name in ("l1_m", "l2_m", "input_link_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"{name} must be a positive finite length in metres, got {value}")
        for lo, hi, joint in zip(self.q_min_rad, self.q_max_rad, ("theta1", "theta2"), strict=True):
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"joint limits of {joint} must be finite with min < max")

    @property
    def r_min_m(self) -> float:
        """Inner radius of the reachable annulus, metres."""
        return abs(self.l1_m - self.l2_m)

    @property
    def r_max_m(self) -> float:
        """Outer radius of the reachable annulus, metres."""
        return self.l1_m + self.l2_m


DEFAULT_GEOMETRY = ArmGeometry()
