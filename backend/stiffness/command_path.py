"""The stiffness the endpoint really gets through the command path (layer: backend mapper).

One implementation, used by the mapper, the maps, the API and the benchmarks: the law the
control process runs (``backend.control.controllers``: :class:`KpController` for ``paper`` /
``secant``, :class:`HybridController` for ``hybrid``) evaluated on the protocol's quantised
values (:class:`backend.stiffness.wire.CommandGrid`): the host reads the 16-bit position
reply, sends p_des, Kp and t_ff through their fields, and the firmware renders
Kp^ (p_des^ - q) + t_ff^ at the *true* angle. Quasi-static: at rest the loop rate does not
change the force; it sets how stale the host's part of the law is while the arm moves
(:attr:`CommandPathAccuracy.host_delay_s`).

Achieved stiffness at an amplitude A, per direction u (unit, over the whole circle):
k_A(u) = u . (F(p0 + A u) - F(p0)) / A, with F the force that holds the endpoint still against
the motors (F = -J^-T tau). The worst-direction error is max_u |k_A(u) - u^T K u| / u^T K u
over the sampled directions (both sides of every axis: the finite-displacement asymmetry is
part of it), and the achieved matrix is the least-squares fit of all (A u, F - F(p0)).

The quantisation floor (QUANTISATION.md): the same measure for the best any host-side law can
do, the "oracle" law whose joint i torque is exact in its own angle (the firmware renders that
continuously) and sees the other joint only through the middle of its position cell.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.stiffness.hybrid import hybrid_command, hybrid_feedforward_nm, target_torque_nm
from backend.stiffness.methods import Method
from backend.stiffness.wire import CommandGrid
from hardware.arm import ArmGeometry, elbow_branch, forward_kinematics, inverse_kinematics_masked
from hardware.arm import jacobian as _jacobian

FloatArray = NDArray[np.float64]

#: A static torque law of the motors: tau_nm(q_true_rad), vectorised over (..., 2).
StaticLaw = Callable[[FloatArray], FloatArray]

#: Amplitudes the mapper reports: a small and a large movement, m (the envelope is added).
REPORTED_AMPLITUDES_M = (0.002, 0.010)
#: Directions sampled over the whole circle by the mapper (the maps use fewer).
MAPPER_DIRECTIONS = 48


class HybridLaw(enum.StrEnum):
    """Which form of the hybrid law (module docstring of :mod:`backend.stiffness.hybrid`)."""

    COMPENSATED = "compensated"  # the control process's law: decoded values, cell middle, dither
    FEEDFORWARD = "feedforward"  # the first form: t_ff = tau_target(q^) - Kp (q0 - q^) as sent


def static_law(
    geometry: ArmGeometry,
    grid: CommandGrid,
    method: Method,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    kp_nm_per_rad: ArrayLike,
    kd_nms_per_rad: ArrayLike,
    *,
    hybrid_law: HybridLaw = HybridLaw.COMPENSATED,
) -> StaticLaw:
    """The firmware's torque at the true angle q under the control process's law (at rest).

    ``q0_rad`` and ``kp_nm_per_rad`` may carry leading dimensions that broadcast against the
    q given to the law (e.g. (n1, n2, 1, 2) against (n1, n2, n_dir, 2)).
    """
    q0 = np.asarray(q0_rad, dtype=np.float64)
    kp = np.asarray(kp_nm_per_rad, dtype=np.float64)
    kd = np.asarray(kd_nms_per_rad, dtype=np.float64)
    k = np.asarray(k_n_per_m, dtype=np.float64)

    def law(q: FloatArray) -> FloatArray:
        qd_des, ff = host_command(geometry, grid, method, k, q0, kp, kd, q, hybrid_law=hybrid_law)
        return grid.firmware_torque_nm(
            q,
            q_des_rad=q0,
            kp_nm_per_rad=kp,
            kd_nms_per_rad=kd,
            tau_ff_nm=ff,
            qd_des_rad_per_s=qd_des,
        )

    return law


def host_command(
    geometry: ArmGeometry,
    grid: CommandGrid,
    method: Method,
    k_n_per_m: FloatArray,
    q0_rad: FloatArray,
    kp_nm_per_rad: FloatArray,
    kd_nms_per_rad: FloatArray,
    q_rad: FloatArray,
    *,
    hybrid_law: HybridLaw = HybridLaw.COMPENSATED,
) -> tuple[FloatArray, FloatArray]:
    """The (qd_des, tau_ff) the control process sends when the joints are at ``q_rad`` (it
    reads them back through the 16-bit reply); p_des = q0 and the gains are the
    prescription's. Shapes (..., 2)."""
    q_reply = grid.reply_q_rad(q_rad)
    zero = np.zeros(np.broadcast_shapes(np.shape(q_reply), np.shape(q0_rad)))
    if method is not Method.HYBRID:
        return zero, zero
    if hybrid_law is HybridLaw.FEEDFORWARD:
        return zero, zero + hybrid_feedforward_nm(
            geometry, k_n_per_m, q0_rad, kp_nm_per_rad, q_reply
        )
    return hybrid_command(geometry, grid, k_n_per_m, q0_rad, kp_nm_per_rad, kd_nms_per_rad, q_reply)


def ideal_law(
    geometry: ArmGeometry,
    method: Method,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    kp_nm_per_rad: ArrayLike,
) -> StaticLaw:
    """The same law without the protocol (continuous values): the mathematics alone."""
    q0 = np.asarray(q0_rad, dtype=np.float64)
    kp = np.asarray(kp_nm_per_rad, dtype=np.float64)
    if method is Method.HYBRID:
        return lambda q: target_torque_nm(geometry, k_n_per_m, q0, q)
    return lambda q: kp * (q0 - q)


def floor_law(
    geometry: ArmGeometry, grid: CommandGrid, k_n_per_m: ArrayLike, q0_rad: ArrayLike
) -> StaticLaw:
    """The oracle law of the quantisation floor: joint i's torque is the target's, exact in
    q_i, with the other joint at the middle of its position cell (QUANTISATION.md)."""
    q0 = np.asarray(q0_rad, dtype=np.float64)

    def law(q: FloatArray) -> FloatArray:
        q = np.asarray(q, dtype=np.float64)
        mid = grid.reply_cell_centre_rad(grid.reply_q_rad(q))
        q_for_1 = np.stack((q[..., 0], mid[..., 1]), axis=-1)
        q_for_2 = np.stack((mid[..., 0], q[..., 1]), axis=-1)
        tau1 = target_torque_nm(geometry, k_n_per_m, q0, q_for_1)[..., 0]
        tau2 = target_torque_nm(geometry, k_n_per_m, q0, q_for_2)[..., 1]
        return np.stack((tau1, tau2), axis=-1)

    return law


def directions(n: int) -> FloatArray:
    """n unit directions evenly over the whole circle, shape (n, 2)."""
    phi = 2.0 * math.pi * np.arange(n) / n
    return np.stack((np.cos(phi), np.sin(phi)), axis=-1)


def holding_force_2x2_n(geometry: ArmGeometry, q: FloatArray, tau: FloatArray) -> FloatArray:
    """F = -J(q)^-T tau (closed-form 2x2; NaN where q is NaN or J singular), (..., 2)."""
    j = _jacobian(geometry, q)
    a, b, c, d = j[..., 0, 0], j[..., 0, 1], j[..., 1, 0], j[..., 1, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        det = a * d - b * c
        # J^T = [[a, c], [b, d]];  (J^T)^-1 = [[d, -c], [-b, a]] / det
        fx = (d * tau[..., 0] - c * tau[..., 1]) / det
        fy = (-b * tau[..., 0] + a * tau[..., 1]) / det
    return -np.stack((fx, fy), axis=-1)


@dataclass(frozen=True, slots=True)
class DirectionalStiffness:
    """Per-direction secant stiffness at one amplitude (leading shape ``...`` of q0).

    Attributes:
        amplitude_m: the displacement amplitude A, m (an array when given one).
        directions: unit directions u, (n, 2).
        k_n_per_m: achieved u . (F(p0 + A u) - F(p0)) / A, (..., n); NaN where p0 + A u is
            unreachable.
        k_designated_n_per_m: u^T K u, (n,) or (..., n).
        k_fit_n_per_m: least-squares matrix of F - F(p0) against A u, symmetrised, (..., 2, 2).
        worst_error: max over directions of |k / k_designated - 1|, (...,); inf if any
            direction is unreachable.
    """

    amplitude_m: FloatArray
    directions: FloatArray
    k_n_per_m: FloatArray
    k_designated_n_per_m: FloatArray
    k_fit_n_per_m: FloatArray
    worst_error: FloatArray


def directional_stiffness_at(
    geometry: ArmGeometry,
    law: StaticLaw,
    q0_rad: ArrayLike,
    k_n_per_m: ArrayLike,
    amplitude_m: float | FloatArray,
    *,
    n_directions: int = MAPPER_DIRECTIONS,
) -> DirectionalStiffness:
    """Evaluate ``law`` at p0 and at p0 + A u for n directions (vectorised over q0 (..., 2);
    ``amplitude_m`` a number or an array broadcasting against q0's leading shape).

    The law must accept q of shape (..., n, 2) (its q0/gains shaped (..., 1, 2) or (2,)).
    """
    amp = np.asarray(amplitude_m, dtype=np.float64)
    if not (np.all(np.isfinite(amp)) and np.all(amp > 0)):
        raise ValueError("the amplitude must be a positive number of metres")
    q0 = np.asarray(q0_rad, dtype=np.float64)
    if amp.ndim:
        q0 = np.broadcast_to(q0, (*np.broadcast_shapes(amp.shape, q0.shape[:-1]), 2))
    k = np.asarray(k_n_per_m, dtype=np.float64)
    u = directions(n_directions)
    p0 = forward_kinematics(geometry, q0)
    a = amp[..., None]  # (..., 1) against the directions
    p = p0[..., None, :] + a[..., None] * u
    q, _ = inverse_kinematics_masked(
        geometry, p, branch=elbow_branch(q0)[..., None], q_near_rad=q0[..., None, :]
    )
    f = holding_force_2x2_n(geometry, q, law(q))
    f0 = holding_force_2x2_n(geometry, q0[..., None, :], law(q0[..., None, :]))
    df = f - f0  # (..., n, 2)
    k_dir = np.einsum("...ni,ni->...n", df, u) / a
    k_des = np.broadcast_to(np.einsum("ni,...ij,nj->...n", u, k, u), k_dir.shape)
    # F - F0 = K_fit (A u): K_fit = (sum df u^T) (sum u u^T)^-1 / A; sum u u^T = n/2 I.
    k_fit = np.einsum("...ni,nj->...ij", df, u) * (2.0 / (n_directions * a[..., None]))
    k_fit = 0.5 * (k_fit + np.swapaxes(k_fit, -1, -2))
    with np.errstate(invalid="ignore"):
        err = np.abs(k_dir / k_des - 1.0)
    worst = np.where(np.all(np.isfinite(err), axis=-1), np.max(np.nan_to_num(err), axis=-1), np.inf)
    return DirectionalStiffness(
        amplitude_m=amp,
        directions=u,
        k_n_per_m=k_dir,
        k_designated_n_per_m=k_des,
        k_fit_n_per_m=k_fit,
        worst_error=worst,
    )


@dataclass(frozen=True, slots=True)
class AmplitudeAccuracy:
    """What the patient feels at one amplitude through the command path (single pose).

    Attributes:
        amplitude_m: displacement amplitude A, m.
        k_achieved_n_per_m: fitted achieved stiffness (2, 2), N/m.
        worst_error: worst-direction relative error of the per-direction stiffness.
        floor: the quantisation floor of the worst-direction error at this pose and amplitude
            (the best any host-side law can do; QUANTISATION.md).
        worst_direction: the direction of the worst error, unit (2,).
        k_directional_n_per_m: per-direction stiffness, (n,).
        k_designated_n_per_m: u^T K u per direction, (n,).
    """

    amplitude_m: float
    k_achieved_n_per_m: FloatArray
    worst_error: float
    floor: float
    worst_direction: FloatArray
    k_directional_n_per_m: FloatArray
    k_designated_n_per_m: FloatArray


@dataclass(frozen=True, slots=True)
class CommandPathAccuracy:
    """The command-path accuracy of one prescription over several amplitudes.

    Attributes:
        amplitudes: one entry per amplitude, ascending.
        host_delay_s: how stale the host's part of the law is while moving: the reply is
            sampled, the command computed and applied, one cycle later, then held for a cycle
            (1.5 control periods), s.
    """

    amplitudes: tuple[AmplitudeAccuracy, ...]
    host_delay_s: float

    @property
    def worst(self) -> AmplitudeAccuracy:
        """The amplitude with the largest worst-direction error."""
        return max(self.amplitudes, key=lambda a: a.worst_error)


def command_path_accuracy(
    geometry: ArmGeometry,
    grid: CommandGrid,
    method: Method,
    k_n_per_m: FloatArray,
    q0_rad: FloatArray,
    kp_nm_per_rad: FloatArray,
    kd_nms_per_rad: FloatArray,
    amplitudes_m: tuple[float, ...],
    *,
    n_directions: int = MAPPER_DIRECTIONS,
    hybrid_law: HybridLaw = HybridLaw.COMPENSATED,
) -> CommandPathAccuracy:
    """Achieved stiffness, worst-direction error and floor at each amplitude (one pose)."""
    law = static_law(
        geometry,
        grid,
        method,
        k_n_per_m,
        q0_rad,
        kp_nm_per_rad,
        kd_nms_per_rad,
        hybrid_law=hybrid_law,
    )
    floor = floor_law(geometry, grid, k_n_per_m, q0_rad)
    amps = np.array(sorted(set(amplitudes_m)), dtype=np.float64)
    ds = directional_stiffness_at(geometry, law, q0_rad, k_n_per_m, amps, n_directions=n_directions)
    fl = directional_stiffness_at(
        geometry, floor, q0_rad, k_n_per_m, amps, n_directions=n_directions
    )
    out: list[AmplitudeAccuracy] = []
    for j, a in enumerate(amps):
        err = np.abs(ds.k_n_per_m[j] / ds.k_designated_n_per_m[j] - 1.0)
        i = int(np.argmax(np.nan_to_num(err, nan=np.inf)))
        out.append(
            AmplitudeAccuracy(
                amplitude_m=float(a),
                k_achieved_n_per_m=ds.k_fit_n_per_m[j],
                worst_error=float(ds.worst_error[j]),
                floor=float(fl.worst_error[j]),
                worst_direction=ds.directions[i],
                k_directional_n_per_m=ds.k_n_per_m[j],
                k_designated_n_per_m=ds.k_designated_n_per_m[j],
            )
        )
    return CommandPathAccuracy(amplitudes=tuple(out), host_delay_s=1.5 * grid.period_s)


def analytic_floor(
    geometry: ArmGeometry,
    grid: CommandGrid,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    amplitude_m: float,
    *,
    n_directions: int = 360,
) -> float:
    """Closed-form upper envelope of the floor (QUANTISATION.md, eq. F):
    max_u sum_i |(J0^-1 u)_i| |Kq_ij| dp / (A u^T K u), Kq = J0^T K J0, j != i."""
    k = np.asarray(k_n_per_m, dtype=np.float64)
    j0 = _jacobian(geometry, np.asarray(q0_rad, dtype=np.float64))
    kq = j0.T @ k @ j0
    b = abs(float(kq[0, 1])) * grid.p_quantum_rad * np.ones(2)
    u = directions(n_directions)
    v = np.linalg.solve(j0, u.T).T  # J0^-1 u, (n, 2)
    num = np.abs(v) @ b
    den = amplitude_m * np.einsum("ni,ij,nj->n", u, k, u)
    return float(np.max(num / den))
