"""Server-side validation of every value a viser control sends (layer: backend viewer, pure).

viser enforces slider ranges and dropdown options only in the browser, and casts whatever a
client sends with ``float(...)`` (so ``"nan"`` and ``"inf"`` arrive as floats). Every value is
therefore checked here before it is previewed or applied: numbers are clamped into range (a
non-finite or non-numeric value falls back to the last good one), choices must be one of the
options.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from backend.stiffness import Method, ellipse_of
from backend.viewer.state import AXIS_UNIT, PrescriptionRequest

METHOD_OPTIONS: tuple[str, ...] = tuple(m.value for m in Method)
AXIS_OPTIONS: tuple[str, ...] = tuple(AXIS_UNIT)


@dataclass(frozen=True, slots=True)
class ControlLimits:
    """Ranges of the viewer's prescription controls (the service's caps still apply on Apply).

    Attributes:
        k_min_n_per_m / k_max_n_per_m: principal stiffness slider range, N/m.
        k_step_n_per_m: slider step, N/m.
        angle_max_deg: the orientation slider spans -angle_max ... +angle_max, degrees (UI edge).
        displacement_m: length of the predicted displacement along the chosen axis, metres.
    """

    k_min_n_per_m: float = 50.0
    k_max_n_per_m: float = 5000.0
    k_step_n_per_m: float = 10.0
    angle_max_deg: float = 90.0
    displacement_m: float = 0.030

    def __post_init__(self) -> None:
        values = (
            self.k_min_n_per_m,
            self.k_max_n_per_m,
            self.k_step_n_per_m,
            self.angle_max_deg,
            self.displacement_m,
        )
        if not all(math.isfinite(v) and v > 0.0 for v in values):
            raise ValueError("control limits must be positive and finite")
        if self.k_min_n_per_m >= self.k_max_n_per_m:
            raise ValueError("k_min_n_per_m must be below k_max_n_per_m")


def clamp_number(value: object, lo: float, hi: float, fallback: float) -> float:
    """``value`` clamped into [lo, hi]; ``fallback`` if it is not a finite real number.

    >>> clamp_number(1e9, 50.0, 5000.0, 1000.0), clamp_number(float("nan"), 0.0, 1.0, 0.5)
    (5000.0, 0.5)
    """
    if isinstance(value, bool) or not isinstance(value, int | float):
        return fallback
    v = float(value)
    if not math.isfinite(v):
        return fallback
    return min(max(v, lo), hi)


def choice(value: object, options: tuple[str, ...], fallback: str) -> str:
    """``value`` if it is one of ``options``, else ``fallback``."""
    return value if isinstance(value, str) and value in options else fallback


@dataclass(frozen=True, slots=True)
class ControlValues:
    """The validated values of one viewer's prescription controls (UI units: degrees)."""

    k1_n_per_m: float = 1000.0
    k2_n_per_m: float = 1000.0
    angle_deg: float = 0.0
    method: str = Method.HYBRID.value
    axis: str = "+x"

    def request(self, limits: ControlLimits) -> PrescriptionRequest:
        """The prescription these values describe (degrees converted to radians here)."""
        ux, uy = AXIS_UNIT[self.axis]
        return PrescriptionRequest(
            k1_n_per_m=self.k1_n_per_m,
            k2_n_per_m=self.k2_n_per_m,
            angle_rad=math.radians(self.angle_deg),
            method=Method(self.method),
            d_m=(limits.displacement_m * ux, limits.displacement_m * uy),
        )


def validated(raw: dict[str, object], limits: ControlLimits, last: ControlValues) -> ControlValues:
    """Validate raw control values (missing keys keep ``last``); never raises."""
    return ControlValues(
        k1_n_per_m=clamp_number(
            raw.get("k1", last.k1_n_per_m),
            limits.k_min_n_per_m,
            limits.k_max_n_per_m,
            last.k1_n_per_m,
        ),
        k2_n_per_m=clamp_number(
            raw.get("k2", last.k2_n_per_m),
            limits.k_min_n_per_m,
            limits.k_max_n_per_m,
            last.k2_n_per_m,
        ),
        angle_deg=clamp_number(
            raw.get("angle", last.angle_deg),
            -limits.angle_max_deg,
            limits.angle_max_deg,
            last.angle_deg,
        ),
        method=choice(raw.get("method", last.method), METHOD_OPTIONS, last.method),
        axis=choice(raw.get("axis", last.axis), AXIS_OPTIONS, last.axis),
    )


def values_from_state(
    k_n_per_m: object, method: object, d_m: object, limits: ControlLimits
) -> ControlValues:
    """Control values describing an active prescription (K (2, 2) N/m, method, d (2,) m).

    The ellipse's axis nearer to +X becomes "k_x", so a diagonal K reads back as k_x, k_y at
    0 deg. Missing or malformed parts fall back to the defaults; values are clamped.
    """
    default = ControlValues()
    raw: dict[str, object] = {}
    k = np.asarray(k_n_per_m, dtype=np.float64) if k_n_per_m is not None else None
    if k is not None and k.shape == (2, 2) and np.all(np.isfinite(k)):
        e = ellipse_of(k)
        k1, k2, a = e.k_major_n_per_m, e.k_minor_n_per_m, math.degrees(e.angle_rad)
        if abs(a) > 45.0:
            k1, k2, a = k2, k1, a - math.copysign(90.0, a)
        raw.update(k1=k1, k2=k2, angle=a)
    if isinstance(method, Method):
        raw["method"] = method.value
    d = np.asarray(d_m, dtype=np.float64) if d_m is not None else None
    if d is not None and d.shape == (2,) and np.all(np.isfinite(d)) and np.any(d != 0.0):
        raw["axis"] = min(AXIS_UNIT, key=lambda name: -float(np.dot(AXIS_UNIT[name], d)))
    return validated(raw, limits, default)
