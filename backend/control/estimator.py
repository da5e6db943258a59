"""State estimate of one control cycle (layer: backend control process, pure numpy).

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

import numpy as np

from backend.control.arm import ArmReading
from backend.control.config import Pair
from hardware.arm import ArmGeometry, forward_kinematics, jacobian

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


def _pair(a: np.ndarray) -> Pair:
    return (float(a[0]), float(a[1]))


def estimate_state(geometry: ArmGeometry, reading: ArmReading) -> ArmState:
    """The state estimate of one reading (see the module docstring for the force sign)."""
    q = np.asarray(reading.q_rad, dtype=np.float64)
    qd = np.asarray(reading.qd_rad_per_s, dtype=np.float64)
    tau = np.asarray(reading.tau_nm, dtype=np.float64)
    j = jacobian(geometry, q)
    p = forward_kinematics(geometry, q)
    pd = j @ qd
    if reading.force_sensor_n is not None:
        force: Pair = reading.force_sensor_n
        source = ForceSource.SENSOR
    elif abs(float(np.linalg.det(j))) > _SINGULAR_DET_M2:
        force = _pair(np.linalg.solve(j.T, tau))
        source = ForceSource.JOINT_TORQUE
    else:
        force = (math.nan, math.nan)
        source = ForceSource.NONE
    return ArmState(
        t_monotonic_s=reading.t_monotonic_s,
        q_rad=reading.q_rad,
        qd_rad_per_s=reading.qd_rad_per_s,
        tau_nm=reading.tau_nm,
        p_m=_pair(p),
        pd_m_per_s=_pair(pd),
        force_n=force,
        force_source=source,
        valid=all(reading.valid),
        fresh=all(reading.fresh),
    )
