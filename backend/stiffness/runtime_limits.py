"""The limits the control process enforces every cycle, as one pure check (layer: backend
mapper; called by the control process's supervisor and by the mapper's envelope check).

The supervisor (``backend.control.supervisor``) calls :func:`command_limit_checks` and
:func:`state_limit_checks` on each cycle's command and state with its ``SafetyLimits``; the
mapper calls the very same functions on the commands and states a prescription produces over
its whole envelope (:mod:`backend.stiffness.envelope`), so "feasible" means "does not trip a
run-time limit" by construction, not by a second copy of the arithmetic.

Both functions are written with operators only (no ``math``/``numpy`` calls), so they take
plain floats (the supervisor, per joint, no array overhead in the loop) or numpy arrays of any
shape (the mapper, vectorised) and return booleans of the same shape. NaN handling is the
supervisor's: a NaN gain or angle fails its range, a NaN torque, speed or force (unknown) is not
over its limit (non-finite commands are refused before these checks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from backend.stiffness.limits import ClinicCaps, MotorLimits
from hardware.arm import ArmGeometry

Pair = tuple[float, float]


@dataclass(frozen=True, slots=True)
class CommandChecks:
    """Which per-joint command limits hold (True: within). Fields are bools or bool arrays."""

    kp_ok: Any
    kd_ok: Any
    torque_ok: Any


def command_limit_checks(
    kp_nm_per_rad: Any,
    kd_nms_per_rad: Any,
    tau_ff_nm: Any,
    tau_command_nm: Any,
    *,
    tau_max_nm: float,
    kp_max_nm_per_rad: float,
    kd_max_nms_per_rad: float,
) -> CommandChecks:
    """One joint's command against the run-time limits.

    Args:
        kp_nm_per_rad / kd_nms_per_rad / tau_ff_nm: the command's fields (joint side).
        tau_command_nm: the torque the command renders at the measured state,
            Kp (q_des - q) + Kd (qd_des - qd) + tau_ff, N m.
        tau_max_nm: largest torque, for the rendered torque and for tau_ff alone, N m.
        kp_max_nm_per_rad / kd_max_nms_per_rad: gain ranges are 0 ... max.
    """
    kp, kd, ff, tau = kp_nm_per_rad, kd_nms_per_rad, tau_ff_nm, tau_command_nm
    return CommandChecks(
        kp_ok=(kp >= 0.0) & (kp <= kp_max_nm_per_rad),
        kd_ok=(kd >= 0.0) & (kd <= kd_max_nms_per_rad),
        torque_ok=((abs(tau) > tau_max_nm) | (abs(ff) > tau_max_nm)) ^ True,
    )


@dataclass(frozen=True, slots=True)
class StateChecks:
    """Which state limits hold (True: within). Fields are bools or bool arrays."""

    wall_ok: Any
    torque_ok: Any


def state_limit_checks(
    q_rad: Any, tau_measured_nm: Any, *, q_min_rad: float, q_max_rad: float, tau_max_nm: float
) -> StateChecks:
    """One joint's measured state against its virtual walls and torque limit."""
    q, tau = q_rad, tau_measured_nm
    return StateChecks(
        wall_ok=(q >= q_min_rad) & (q <= q_max_rad),
        torque_ok=(abs(tau) > tau_max_nm) ^ True,
    )


def speed_ok(speed_m_per_s: Any, *, speed_max_m_per_s: float) -> Any:
    """The endpoint speed limit."""
    return (speed_m_per_s > speed_max_m_per_s) ^ True


def force_ok(force_magnitude_n: Any, *, force_max_n: float) -> Any:
    """The interaction force limit (a non-finite force is no reading: it passes, as in the
    supervisor)."""
    f = force_magnitude_n
    return ((f > force_max_n) & (f < math.inf)) ^ True


@dataclass(frozen=True, slots=True)
class RuntimeLimits:
    """The control process's per-cycle limits (the values of ``SafetyLimits``), per joint.

    Attributes:
        tau_max_nm: largest commanded, feed-forward or measured joint torque, N m.
        kp_max_nm_per_rad / kd_max_nms_per_rad: gain ranges 0 ... max.
        q_min_rad / q_max_rad: virtual walls, rad.
        endpoint_speed_max_m_per_s: endpoint speed limit, m/s.
        force_max_n: interaction force limit, N.
    """

    tau_max_nm: Pair
    kp_max_nm_per_rad: Pair
    kd_max_nms_per_rad: Pair
    q_min_rad: Pair
    q_max_rad: Pair
    endpoint_speed_max_m_per_s: float = 1.0
    force_max_n: float = 100.0

    def __post_init__(self) -> None:
        for name in ("tau_max_nm", "kp_max_nm_per_rad", "kd_max_nms_per_rad"):
            if not all(math.isfinite(v) and v > 0 for v in getattr(self, name)):
                raise ValueError(f"{name} must be positive numbers")

    @classmethod
    def of(
        cls,
        geometry: ArmGeometry,
        motors: tuple[MotorLimits, MotorLimits],
        caps: ClinicCaps,
        *,
        endpoint_speed_max_m_per_s: float = 1.0,
    ) -> RuntimeLimits:
        """The limits the service gives the control process for these motors and caps (as
        ``backend.app.robot`` builds ``SafetyLimits``: the motors' torque limit, the Kp cap,
        the joint limits as walls, the clinic's force cap)."""

        def kp(m: MotorLimits) -> float:
            cap = caps.kp_max_nm_per_rad
            return m.kp_max_nm_per_rad if cap is None else min(m.kp_max_nm_per_rad, cap)

        return cls(
            tau_max_nm=(motors[0].torque_limit_nm, motors[1].torque_limit_nm),
            kp_max_nm_per_rad=(kp(motors[0]), kp(motors[1])),
            kd_max_nms_per_rad=(motors[0].kd_max_nms_per_rad, motors[1].kd_max_nms_per_rad),
            q_min_rad=geometry.q_min_rad,
            q_max_rad=geometry.q_max_rad,
            endpoint_speed_max_m_per_s=endpoint_speed_max_m_per_s,
            force_max_n=caps.force_max_n,
        )
