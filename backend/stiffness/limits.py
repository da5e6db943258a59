"""Actuator limits and clinic caps the mapper checks against (layer: backend mapper).

Values, not configuration loading: the application's start-up builds them from settings.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, fields


def _check_positive(obj: object) -> None:
    for f in fields(obj):  # type: ignore[arg-type]
        value = getattr(obj, f.name)
        if value is None:
            continue
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ValueError(
                f"{type(obj).__name__}.{f.name} must be a positive number, got {value}"
            )


@dataclass(frozen=True, slots=True)
class MotorLimits:
    """One actuator's command ranges (AK70-10 defaults from shared/design/AK70-10.md).

    Attributes:
        kp_max_nm_per_rad: largest position gain, N m/rad.
        kd_max_nms_per_rad: largest damping gain, N m s/rad.
        torque_peak_nm: peak output torque, N m.
        torque_continuous_nm: optional lower continuous torque limit, N m.
    """

    kp_max_nm_per_rad: float = 500.0
    kd_max_nms_per_rad: float = 5.0
    torque_peak_nm: float = 25.0
    torque_continuous_nm: float | None = None

    def __post_init__(self) -> None:
        _check_positive(self)

    @property
    def torque_limit_nm(self) -> float:
        """The torque bound a prescription is checked against: the lower of peak and continuous."""
        if self.torque_continuous_nm is None:
            return self.torque_peak_nm
        return min(self.torque_peak_nm, self.torque_continuous_nm)


AK70_10 = MotorLimits()


@dataclass(frozen=True, slots=True)
class ClinicCaps:
    """Clinic-wide caps and guards (a patient's caps may only tighten these).

    Attributes:
        k_max_n_per_m: largest principal endpoint stiffness a prescription may ask for, N/m.
        force_max_n: largest endpoint force along the checked path, N.
        min_singularity_margin_rad: smallest allowed distance of a pose from the singularity.
        min_joint_motion_share: smallest share |dq_i|/|dq| of a joint in the predicted motion
            for ``paper``/``secant`` (below it the ratio in eqs. 11-12 is ill-conditioned).
        kp_max_nm_per_rad: optional clinic cap on joint stiffness below the motor's, N m/rad.
    """

    k_max_n_per_m: float = 5000.0
    force_max_n: float = 100.0
    min_singularity_margin_rad: float = math.radians(10.0)
    min_joint_motion_share: float = 0.02
    kp_max_nm_per_rad: float | None = None

    def __post_init__(self) -> None:
        _check_positive(self)


class LimitKind(enum.StrEnum):
    """Which limit a prescription violates."""

    JOINT_STIFFNESS_NEGATIVE = "joint_stiffness_negative"
    JOINT_STIFFNESS_MAX = "joint_stiffness_max"
    JOINT_MOTION = "joint_motion"
    DAMPING_MAX = "damping_max"
    TORQUE = "torque"
    SINGULARITY = "singularity"
    JOINT_LIMIT = "joint_limit"
    ENDPOINT_STIFFNESS = "endpoint_stiffness"
    FORCE = "force"
    FEEDFORWARD_TORQUE = "feedforward_torque"
    WORKSPACE = "workspace"


@dataclass(frozen=True, slots=True)
class Violation:
    """One violated limit: which, the value, the bound, and a sentence for the therapist.

    ``joint`` is 1 or 2 when the limit is per joint, else None. ``value`` and ``bound`` are in
    ``unit`` (SI).
    """

    limit: LimitKind
    value: float
    bound: float
    unit: str
    message: str
    joint: int | None = None
