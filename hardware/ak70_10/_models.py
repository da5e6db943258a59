"""Layer: protocol codec (pure). Per-model range tables of the AK-series MIT-mode protocol.

The ranges are *data*: the firmware scales every field onto these ranges, so a table that differs
from the firmware rescales every value. Public sources disagree on some of them (the AK70-10
torque range is quoted as ±24, ±24.8 and ±25 N·m), so a unit's real range can be given with
:func:`motor_model` or :meth:`MotorModel.with_ranges`.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

__all__ = ["MOTOR_MODELS", "MotorModel", "Range", "motor_model"]


@dataclass(frozen=True)
class Range:
    """A closed interval ``[min_value, max_value]`` of one protocol field, in the field's unit."""

    min_value: float
    max_value: float

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_value) and math.isfinite(self.max_value)):
            raise ValueError(f"range bounds must be finite, got {self}")
        if not self.min_value < self.max_value:
            raise ValueError(f"range needs min_value < max_value, got {self}")

    @classmethod
    def symmetric(cls, half_width: float) -> Range:
        """The range ``[-half_width, +half_width]``."""
        return cls(-half_width, half_width)

    @property
    def span(self) -> float:
        """``max_value - min_value``, in the field's unit."""
        return self.max_value - self.min_value

    def contains(self, x: float) -> bool:
        """Whether ``x`` lies inside the closed interval."""
        return self.min_value <= x <= self.max_value


@dataclass(frozen=True)
class MotorModel:
    """The scaling ranges of one motor model (output-shaft units: rad, rad/s, N·m).

    Attributes:
        name: model name, e.g. ``"AK70-10"``.
        p_rad: position range, rad (16-bit field).
        v_rad_per_s: velocity range, rad/s (12-bit field).
        t_nm: torque range, N·m (12-bit feed-forward and reply torque fields).
        kp_nm_per_rad: stiffness gain range, N·m/rad (12-bit field).
        kd_nms_per_rad: damping gain range, N·m·s/rad (12-bit field).
        gear_ratio: reduction ratio (10.0 for 10:1); informational, not used in scaling.
    """

    name: str
    p_rad: Range
    v_rad_per_s: Range
    t_nm: Range
    kp_nm_per_rad: Range
    kd_nms_per_rad: Range
    gear_ratio: float

    def with_ranges(
        self,
        *,
        p_max_rad: float | None = None,
        v_max_rad_per_s: float | None = None,
        t_max_nm: float | None = None,
        kp_max_nm_per_rad: float | None = None,
        kd_max_nms_per_rad: float | None = None,
    ) -> MotorModel:
        """A copy with some symmetric (p, v, t) or ``0…max`` (kp, kd) ranges replaced."""

        def sym(x: float | None, old: Range) -> Range:
            return old if x is None else Range.symmetric(x)

        def pos(x: float | None, old: Range) -> Range:
            return old if x is None else Range(0.0, x)

        return dataclasses.replace(
            self,
            p_rad=sym(p_max_rad, self.p_rad),
            v_rad_per_s=sym(v_max_rad_per_s, self.v_rad_per_s),
            t_nm=sym(t_max_nm, self.t_nm),
            kp_nm_per_rad=pos(kp_max_nm_per_rad, self.kp_nm_per_rad),
            kd_nms_per_rad=pos(kd_max_nms_per_rad, self.kd_nms_per_rad),
        )


def _model(name: str, *, v_max: float, t_max: float, gear_ratio: float) -> MotorModel:
    return MotorModel(
        name=name,
        p_rad=Range.symmetric(12.5),
        v_rad_per_s=Range.symmetric(v_max),
        t_nm=Range.symmetric(t_max),
        kp_nm_per_rad=Range(0.0, 500.0),
        kd_nms_per_rad=Range(0.0, 5.0),
        gear_ratio=gear_ratio,
    )


MOTOR_MODELS: Mapping[str, MotorModel] = MappingProxyType(
    {
        m.name: m
        for m in (
            _model("AK70-10", v_max=50.0, t_max=25.0, gear_ratio=10.0),
            _model("AK80-9", v_max=50.0, t_max=18.0, gear_ratio=9.0),
            _model("AK10-9", v_max=50.0, t_max=65.0, gear_ratio=9.0),
            _model("AK60-6", v_max=45.0, t_max=15.0, gear_ratio=6.0),
        )
    }
)
"""Registry of the known models, by name (read-only)."""


def motor_model(name: str, *, t_max_nm: float | None = None) -> MotorModel:
    """The registered model ``name``, optionally with this unit's real torque range ±t_max_nm.

    Raises:
        KeyError: unknown model name.
    """
    try:
        model = MOTOR_MODELS[name]
    except KeyError:
        known = ", ".join(sorted(MOTOR_MODELS))
        raise KeyError(f"unknown motor model {name!r}; known: {known}") from None
    return model if t_max_nm is None else model.with_ranges(t_max_nm=t_max_nm)
