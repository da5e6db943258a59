"""State estimate of one control cycle (layer: backend control process, pure math).

From an :class:`~backend.control.arm.ArmReading`: joint angles and velocities as measured, the
endpoint position p = FK(q) and velocity J q̇, and the interaction force.

Force sign (written once): ``force_n`` is the force the **arm applies to the environment** (the
patient's hand, the rig), base frame, N — what the F/T sensor measures and what STIFFNESS.md
writes as F = −K (p − p0). Without a sensor it is estimated quasi-statically from the measured
joint torques: the arm is in equilibrium when τ + Jᵀ f_on_arm = 0, so F = −f_on_arm = J⁻ᵀ τ.
Within ``_SINGULAR_DET_M2`` of a singular pose J⁻ᵀ does not exist and the estimate is NaN
(``force_source`` NONE); the supervisor then skips the force check and the pose check applies.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from backend.control.arm import ArmReading
from backend.control.config import Pair
from hardware.arm import ArmGeometry

__all__ = ["ArmState", "ForceSource", "estimate_state"]

_SINGULAR_DET_M2 = 1e-4


class ForceSource(enum.StrEnum):
    """Where the interaction force estimate came from."""

    SENSOR = "sensor"
    JOINT_TORQUE = "joint_torque"
    NONE = "none"


@dataclass(frozen=True, slots=True)
class ArmState:
    """The control loop's estimate for one cycle (base frame, SI).

    Attributes:
        t_monotonic_s: time of the reading, s.
        q_rad / qd_rad_per_s / tau_nm: joint angles, velocities and measured torques.
        p_m: endpoint position, m. pd_m_per_s: endpoint velocity, m/s.
        force_n: interaction force the arm applies to the environment, N (NaN if unknown).
        force_source: sensor, joint torques, or none.
        valid: both motors have answered at least once (else q is meaningless).
        fresh: both motors answered this cycle.
    """

    t_monotonic_s: float
    q_rad: Pair
    qd_rad_per_s: Pair
    tau_nm: Pair
    p_m: Pair
    pd_m_per_s: Pair
    force_n: Pair
    force_source: ForceSource
    valid: bool
    fresh: bool

    @property
    def endpoint_speed_m_per_s(self) -> float:
        """|ṗ|, m/s."""
        return math.hypot(self.pd_m_per_s[0], self.pd_m_per_s[1])

    @property
    def force_magnitude_n(self) -> float:
        """|F|, N (NaN if unknown)."""
        return math.hypot(self.force_n[0], self.force_n[1])


def estimate_state(geometry: ArmGeometry, reading: ArmReading) -> ArmState:
    """The state estimate of one reading (see the module docstring for the force sign).

    Plain floats (once a cycle, 2-vectors): p = FK(q) and ṗ = J q̇ as
    :func:`hardware.arm.forward_kinematics` and :func:`hardware.arm.jacobian` define them,
    J⁻ᵀ τ by Cramer's rule.
    """
    q1, q2 = reading.q_rad
    qd1, qd2 = reading.qd_rad_per_s
    l1, l2 = geometry.l1_m, geometry.l2_m
    s1, c1, s2, c2 = math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2)
    # J = [[j11, j12], [j21, j22]] = [[-l1 s1, -l2 c2], [l1 c1, -l2 s2]]
    j11, j12, j21, j22 = -l1 * s1, -l2 * c2, l1 * c1, -l2 * s2
    p_m = (l1 * c1 - l2 * s2, l1 * s1 + l2 * c2)
    pd_m_per_s = (j11 * qd1 + j12 * qd2, j21 * qd1 + j22 * qd2)
    det = j11 * j22 - j12 * j21
    if reading.force_sensor_n is not None:
        force: Pair = reading.force_sensor_n
        source = ForceSource.SENSOR
    elif abs(det) > _SINGULAR_DET_M2:
        # Jᵀ F = τ: F = (Jᵀ)⁻¹ τ
        tau1, tau2 = reading.tau_nm
        force = ((j22 * tau1 - j21 * tau2) / det, (j11 * tau2 - j12 * tau1) / det)
        source = ForceSource.JOINT_TORQUE
    else:
        force = (math.nan, math.nan)
        source = ForceSource.NONE
    return ArmState(
        t_monotonic_s=reading.t_monotonic_s,
        q_rad=reading.q_rad,
        qd_rad_per_s=reading.qd_rad_per_s,
        tau_nm=reading.tau_nm,
        p_m=p_m,
        pd_m_per_s=pd_m_per_s,
        force_n=force,
        force_source=source,
        valid=reading.valid[0] and reading.valid[1],
        fresh=reading.fresh[0] and reading.fresh[1],
    )
