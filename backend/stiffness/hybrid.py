"""The hybrid controller's torque law (layer: backend mapper, pure numpy).

The control loop runs this every cycle. Each motor's firmware renders its Kp about q0 (the
gains are diag(J0^T K J0)); the host adds the feed-forward

    tau_ff(q) = tau_target(q) - Kp * (q0 - q),   tau_target(q) = -J(q)^T K (p(q) - p0),

so the motor's total torque Kp (q0 - q) + tau_ff = tau_target(q): the endpoint feels exactly the
Cartesian spring K about p0, in every direction and at any distance (quasi-statically).

Damping rule (documented once): Kd_i = 2 zeta sqrt(Kp_i I_i), the critical-damping value of a
joint with stiffness Kp_i and a nominal inertia I_i about it (arm plus a forearm), scaled by the
damping ratio zeta. Defaults: zeta = 0.4, I = (0.06, 0.03) kg m^2.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.arm import ArmGeometry, forward_kinematics, jacobian

FloatArray = NDArray[np.float64]

DEFAULT_DAMPING_RATIO = 0.4
DEFAULT_JOINT_INERTIA_KG_M2 = (0.06, 0.03)


def target_torque_nm(
    geometry: ArmGeometry, k_n_per_m: ArrayLike, q0_rad: ArrayLike, q_rad: ArrayLike
) -> FloatArray:
    """Joint torque rendering the Cartesian spring: -J(q)^T K (p(q) - p0), N m, shape (..., 2)."""
    q = np.asarray(q_rad, dtype=np.float64)
    dp = forward_kinematics(geometry, q) - forward_kinematics(geometry, q0_rad)
    force_n = -(np.asarray(k_n_per_m, dtype=np.float64) @ dp[..., None])
    return (np.swapaxes(jacobian(geometry, q), -1, -2) @ force_n)[..., 0]


def hybrid_feedforward_nm(
    geometry: ArmGeometry,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    kp_nm_per_rad: ArrayLike,
    q_rad: ArrayLike,
) -> FloatArray:
    """tau_ff(q) = tau_target(q) - Kp * (q0 - q), N m, shape (..., 2)."""
    q = np.asarray(q_rad, dtype=np.float64)
    q0 = np.asarray(q0_rad, dtype=np.float64)
    return target_torque_nm(geometry, k_n_per_m, q0, q) - np.asarray(kp_nm_per_rad) * (q0 - q)


def damping_from_stiffness(
    kp_nm_per_rad: ArrayLike,
    *,
    damping_ratio: float = DEFAULT_DAMPING_RATIO,
    joint_inertia_kg_m2: tuple[float, float] = DEFAULT_JOINT_INERTIA_KG_M2,
) -> FloatArray:
    """Kd_i = 2 zeta sqrt(max(Kp_i, 0) I_i), N m s/rad, shape (..., 2)."""
    kp = np.maximum(np.asarray(kp_nm_per_rad, dtype=np.float64), 0.0)
    return 2.0 * damping_ratio * np.sqrt(kp * np.asarray(joint_inertia_kg_m2))
