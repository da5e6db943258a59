"""Feasibility of a mapped prescription against the actuators and the clinic caps.

Layer: backend mapper, pure numpy. Nothing is clamped: every violation is reported with the
limit, the value and the bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.stiffness.limits import ClinicCaps, LimitKind, MotorLimits, Violation
from hardware.arm import ArmGeometry, singularity_margin_rad

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class FeasibilityInputs:
    """Everything the checks look at (SI). Per-joint arrays have shape (2,).

    Attributes:
        k_theta_nm_per_rad: commanded joint stiffnesses (Kp).
        kd_nms_per_rad: commanded damping (Kd).
        joint_motion_share: |dq_i|/|dq| of the predicted motion (None for hybrid).
        k_target_n_per_m: target stiffness (2, 2).
        q_checked_rad: every pose the prescription visits (reference, predicted, path), (n, 2).
        tau_checked_nm: motor torque at each of those poses, (n, 2).
        force_checked_n: endpoint force at each of those poses, (n, 2).
    """

    k_theta_nm_per_rad: FloatArray
    kd_nms_per_rad: FloatArray
    joint_motion_share: FloatArray | None
    k_target_n_per_m: FloatArray
    q_checked_rad: FloatArray
    tau_checked_nm: FloatArray
    force_checked_n: FloatArray


def check_feasibility(
    geometry: ArmGeometry,
    inputs: FeasibilityInputs,
    *,
    motors: tuple[MotorLimits, MotorLimits],
    caps: ClinicCaps,
) -> list[Violation]:
    """All violated limits, in a stable order (empty when feasible)."""
    out: list[Violation] = []
    out += _joint_checks(inputs, motors, caps)
    out += _pose_checks(geometry, inputs.q_checked_rad, caps)
    out += _endpoint_checks(inputs, caps)
    return out


def _joint_checks(
    inputs: FeasibilityInputs, motors: tuple[MotorLimits, MotorLimits], caps: ClinicCaps
) -> list[Violation]:
    out: list[Violation] = []
    for i, motor in enumerate(motors):
        joint = i + 1
        k = float(inputs.k_theta_nm_per_rad[i])
        share = None if inputs.joint_motion_share is None else inputs.joint_motion_share[i]
        if share is not None and not (share >= caps.min_joint_motion_share):
            out.append(
                Violation(
                    LimitKind.JOINT_MOTION,
                    float(share) if math.isfinite(share) else 0.0,
                    caps.min_joint_motion_share,
                    "1",
                    f"joint {joint} takes only {float(share) * 100:.2f} % of the predicted motion "
                    f"(minimum {caps.min_joint_motion_share * 100:.2f} %): its stiffness from "
                    "the predicted displacement is ill-conditioned; choose another direction or "
                    "the hybrid method",
                    joint,
                )
            )
        kp_max = motor.kp_max_nm_per_rad
        if caps.kp_max_nm_per_rad is not None:
            kp_max = min(kp_max, caps.kp_max_nm_per_rad)
        if math.isfinite(k) and k < 0.0:
            out.append(
                Violation(
                    LimitKind.JOINT_STIFFNESS_NEGATIVE,
                    k,
                    0.0,
                    "N·m/rad",
                    f"joint {joint} would need a negative stiffness of {k:.2f} N·m/rad, which the "
                    "motor cannot render",
                    joint,
                )
            )
        elif math.isfinite(k) and k > kp_max:
            out.append(
                Violation(
                    LimitKind.JOINT_STIFFNESS_MAX,
                    k,
                    kp_max,
                    "N·m/rad",
                    f"joint {joint} stiffness {k:.1f} N·m/rad exceeds the limit "
                    f"{kp_max:.1f} N·m/rad by {k - kp_max:.1f} N·m/rad",
                    joint,
                )
            )
        kd = float(inputs.kd_nms_per_rad[i])
        if not (0.0 <= kd <= motor.kd_max_nms_per_rad):
            out.append(
                Violation(
                    LimitKind.DAMPING_MAX,
                    kd,
                    motor.kd_max_nms_per_rad,
                    "N·m·s/rad",
                    f"joint {joint} damping {kd:.3f} N·m·s/rad is outside 0 ... "
                    f"{motor.kd_max_nms_per_rad:.3f} N·m·s/rad",
                    joint,
                )
            )
        tau = np.abs(inputs.tau_checked_nm[:, i])
        tau_peak = float(np.max(tau)) if np.all(np.isfinite(tau)) else math.inf
        bound = motor.torque_limit_nm
        if tau_peak > bound and math.isfinite(k):
            out.append(
                Violation(
                    LimitKind.TORQUE,
                    tau_peak,
                    bound,
                    "N·m",
                    f"joint {joint} would need {tau_peak:.2f} N·m at the predicted displacement "
                    f"or along the path, above the limit {bound:.2f} N·m by "
                    f"{tau_peak - bound:.2f} N·m",
                    joint,
                )
            )
    return out


def _pose_checks(geometry: ArmGeometry, q: FloatArray, caps: ClinicCaps) -> list[Violation]:
    out: list[Violation] = []
    margin = singularity_margin_rad(q)
    worst = float(np.min(margin))
    if worst < caps.min_singularity_margin_rad:
        out.append(
            Violation(
                LimitKind.SINGULARITY,
                worst,
                caps.min_singularity_margin_rad,
                "rad",
                f"the arm comes within {math.degrees(worst):.2f} deg of the singularity (links "
                f"aligned or folded); the minimum is "
                f"{math.degrees(caps.min_singularity_margin_rad):.2f} deg",
            )
        )
    lo = np.asarray(geometry.q_min_rad)
    hi = np.asarray(geometry.q_max_rad)
    for i in range(2):
        below = float(np.min(q[:, i]))
        above = float(np.max(q[:, i]))
        if below < lo[i]:
            out.append(_limit_violation(i, below, float(lo[i]), "below"))
        if above > hi[i]:
            out.append(_limit_violation(i, above, float(hi[i]), "above"))
    return out


def _limit_violation(i: int, value: float, bound: float, side: str) -> Violation:
    return Violation(
        LimitKind.JOINT_LIMIT,
        value,
        bound,
        "rad",
        f"joint {i + 1} reaches {math.degrees(value):.2f} deg, {side} its limit "
        f"{math.degrees(bound):.2f} deg by {abs(math.degrees(value - bound)):.2f} deg",
        i + 1,
    )


def _endpoint_checks(inputs: FeasibilityInputs, caps: ClinicCaps) -> list[Violation]:
    out: list[Violation] = []
    k_major = float(np.max(np.linalg.eigvalsh(inputs.k_target_n_per_m)))
    if k_major > caps.k_max_n_per_m:
        out.append(
            Violation(
                LimitKind.ENDPOINT_STIFFNESS,
                k_major,
                caps.k_max_n_per_m,
                "N/m",
                f"the requested stiffness {k_major:.0f} N/m exceeds the cap "
                f"{caps.k_max_n_per_m:.0f} N/m",
            )
        )
    f = np.linalg.norm(inputs.force_checked_n, axis=-1)
    f_peak = float(np.max(f)) if np.all(np.isfinite(f)) else math.inf
    if math.isfinite(f_peak) and f_peak > caps.force_max_n:
        out.append(
            Violation(
                LimitKind.FORCE,
                f_peak,
                caps.force_max_n,
                "N",
                f"the endpoint force reaches {f_peak:.1f} N, above the cap "
                f"{caps.force_max_n:.1f} N",
            )
        )
    return out
