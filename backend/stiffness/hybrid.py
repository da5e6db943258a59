"""The hybrid controller's torque law (layer: backend mapper, pure numpy).

The control loop runs this every cycle. The law (STIFFNESS.md): every motor's total torque is
tau_target(q) = -J(q)^T K (p(q) - p0), so the endpoint feels exactly the Cartesian spring K
about p0, in every direction and at any distance (quasi-statically). The gains are
Kp = diag(J0^T K J0): each motor's own PD renders the diagonal of the joint stiffness
continuously, and the host supplies the rest once a cycle from the position it reads back.

How the command carries it (:func:`hybrid_command`, the law the control process runs;
``backend/stiffness/QUANTISATION.md`` derives why): the firmware renders, at rest,
Kp^ (q0^ - q) + Kd^ v_des^ + t_ff^ with the *decoded* values (^) at the true angle q, while the
host knows q only as the truncated 16-bit reply q^. The host therefore takes the middle q~ of
the reply's cell and wants the constant part Kd^ v_des^ + t_ff^ = tau_target(q~) - Kp^ (q0^ -
q~). The 12-bit t_ff alone would miss it by up to half a code (12 mN m on the AK70-10); a few
velocity codes about zero, scaled by Kd^, act as a vernier on it
(:meth:`backend.stiffness.wire.CommandGrid.vernier`), a static command, so the arm still comes
to rest. What remains is what no host-side law can remove: joint i's torque depends on the
other joint's angle, which the host knows only to one position code (the quantisation floor).

:func:`hybrid_feedforward_nm` is the first form of the law (p_des = q0, t_ff = tau_target(q) -
Kp (q0 - q), sent as it is): the exercises still run it, and the benchmarks compare with it.

Damping rule (documented once): Kd_i = 2 zeta sqrt(Kp_i I_i), the critical-damping value of a
joint with stiffness Kp_i and a nominal inertia I_i about it (arm plus a forearm), scaled by the
damping ratio zeta. Defaults: zeta = 0.4, I = (0.06, 0.03) kg m^2.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.stiffness.wire import CommandGrid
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


def hybrid_command(
    geometry: ArmGeometry,
    grid: CommandGrid,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    kp_nm_per_rad: ArrayLike,
    kd_nms_per_rad: ArrayLike,
    q_reply_rad: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """The hybrid command for a position reply (module docstring): ``(qd_des, tau_ff)`` to
    send with p_des = q0 and the prescription's Kp, Kd.

    Args:
        geometry: the arm.
        grid: the protocol's quantisation (motor model, calibration signs).
        k_n_per_m: target stiffness (2, 2), N/m.
        q0_rad: reference configuration, sent as p_des, (..., 2), rad.
        kp_nm_per_rad / kd_nms_per_rad: the gains sent (the firmware decodes them on its grid).
        q_reply_rad: the joint angles read back (on the reply's grid), (..., 2), rad.

    Returns:
        qd_des in rad/s and tau_ff in N m, each (..., 2), as sent (middles of their codes).
    """
    q_mid = grid.reply_cell_centre_rad(q_reply_rad)
    kp_hat = grid.command_kp(kp_nm_per_rad)
    q0_hat = grid.command_q_rad(q0_rad)
    offset = target_torque_nm(geometry, k_n_per_m, q0_rad, q_mid) - kp_hat * (q0_hat - q_mid)
    return grid.vernier(offset, kd_nms_per_rad)


def hybrid_command_pair(
    geometry: ArmGeometry,
    grid: CommandGrid,
    k_n_per_m: FloatArray,
    q0_rad: FloatArray,
    decoded_kp_q0: tuple[FloatArray, FloatArray],
    kd_nms_per_rad: tuple[float, float],
    q_reply_rad: tuple[float, float],
) -> tuple[tuple[float, float], tuple[float, float]]:
    """:func:`hybrid_command` for one cycle, the control loop's path (plain floats out; the
    same values: ``tests/backend/stiffness/test_wire.py``). ``decoded_kp_q0`` is
    ``(grid.command_kp(kp), grid.command_q_rad(q0))``, constant for a prescription."""
    kp_hat, q0_hat = decoded_kp_q0
    half = 0.5 * grid.p_quantum_rad
    q_mid = np.array((q_reply_rad[0] + half * grid.signs[0], q_reply_rad[1] + half * grid.signs[1]))
    offset = target_torque_nm(geometry, k_n_per_m, q0_rad, q_mid) - kp_hat * (q0_hat - q_mid)
    return grid.vernier_pair((float(offset[0]), float(offset[1])), kd_nms_per_rad)
