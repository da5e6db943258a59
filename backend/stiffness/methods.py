"""The three joint-stiffness mapping methods (layer: backend mapper, pure numpy).

All functions are vectorised: ``q0_rad`` has shape (..., 2), the target ``k_n_per_m`` has shape
(2, 2) or (..., 2, 2) and the predicted displacement ``d_m`` shape (2,) or (..., 2).

Methods (shared/design/STIFFNESS.md):

``paper``
    Equations (9)-(12) of the paper: K_q = J0^T K J0 + sum_i (K d)_i H0_i with the Jacobian J0
    and second derivatives H0 at q0 and the spring deformation set to d; the predicted joint
    displacement dq = IK(p0 + d) - q0 (exact inverse kinematics); then
    k_t1 = Kq11 + (dq2/dq1) Kq12 and k_t2 = Kq22 + (dq1/dq2) Kq21.
``secant``
    Exact at the predicted displacement: q1 = IK(p0 + d), tau = J(q1)^T K d, k_ti = tau_i/dq_i,
    so the endpoint force at p0 + d equals K d.
``hybrid``
    Each motor's Kp renders diag(J0^T K J0); the host adds, every cycle, the feed-forward
    tau_ff(q) = tau_target(q) - Kp * (q0 - q), with tau_target(q) = -J(q)^T K (p(q) - p0), so the
    endpoint feels K in every direction. See :mod:`backend.stiffness.hybrid`.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.arm import (
    ArmGeometry,
    elbow_branch,
    forward_kinematics,
    inverse_kinematics_masked,
    jacobian,
    second_derivatives,
)

FloatArray = NDArray[np.float64]


class Method(enum.StrEnum):
    """A joint-stiffness mapping method."""

    PAPER = "paper"
    SECANT = "secant"
    HYBRID = "hybrid"


@dataclass(frozen=True, slots=True)
class JointStiffness:
    """What a method gives, for one pose or an array of poses (leading shape ``...``).

    Attributes:
        method: the method used.
        k_theta_nm_per_rad: the diagonal joint stiffnesses to command as Kp, shape (..., 2).
            Not finite where the predicted motion leaves a joint still (see ``joint_motion_share``).
        kq_nm_per_rad: the torsional stiffness matrix K_q, shape (..., 2, 2) (paper: eq. 9 at q0
            with deformation d; secant and hybrid: J0^T K J0).
        delta_q_rad: predicted joint displacement IK(p0 + d) - q0, shape (..., 2); NaN where
            p0 + d is unreachable.
        reachable: whether p0 + d lies in the workspace, shape (...,).
        joint_motion_share: |dq_i| / |dq|, shape (..., 2): how much each joint takes part in
            the predicted motion (the ratios in eqs. 11-12 explode as it approaches zero).
    """

    method: Method
    k_theta_nm_per_rad: FloatArray
    kq_nm_per_rad: FloatArray
    delta_q_rad: FloatArray
    reachable: NDArray[np.bool_]
    joint_motion_share: FloatArray


def _jt_k_j(j: FloatArray, k: FloatArray) -> FloatArray:
    """J^T K J for stacks of 2x2 matrices."""
    return np.swapaxes(j, -1, -2) @ k @ j


def predicted_joint_displacement(
    geometry: ArmGeometry, q0_rad: FloatArray, d_m: FloatArray
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """dq = IK(p0 + d) - q0 on the branch of q0, and whether p0 + d is reachable."""
    p1 = forward_kinematics(geometry, q0_rad) + d_m
    q1, ok = inverse_kinematics_masked(geometry, p1, branch=elbow_branch(q0_rad), q_near_rad=q0_rad)
    return q1 - q0_rad, ok


def joint_stiffness(
    geometry: ArmGeometry,
    q0_rad: ArrayLike,
    k_n_per_m: ArrayLike,
    d_m: ArrayLike,
    method: Method,
) -> JointStiffness:
    """Map a Cartesian stiffness to diagonal joint stiffnesses with ``method``.

    Args:
        geometry: the arm.
        q0_rad: reference configuration(s), shape (..., 2), radians.
        k_n_per_m: target Cartesian stiffness, shape (2, 2) or (..., 2, 2), N/m (validated by
            the caller: :func:`backend.stiffness.target.validate_stiffness`).
        d_m: predicted endpoint displacement, shape (2,) or (..., 2), metres.
        method: which mapping.
    """
    q0 = np.asarray(q0_rad, dtype=np.float64)
    k = np.asarray(k_n_per_m, dtype=np.float64)
    d = np.asarray(d_m, dtype=np.float64)
    j0 = jacobian(geometry, q0)
    dq, ok = predicted_joint_displacement(geometry, q0, d)
    kq0 = _jt_k_j(j0, k)
    # Divisions by a still joint give inf/NaN on purpose: the caller reports them.
    with np.errstate(divide="ignore", invalid="ignore"):
        share = np.abs(dq) / np.sqrt(np.sum(dq * dq, axis=-1, keepdims=True))
        k_theta = np.empty(dq.shape)
        if method is Method.HYBRID:
            kq = kq0
            k_theta[..., 0] = kq0[..., 0, 0]
            k_theta[..., 1] = kq0[..., 1, 1]
        elif method is Method.PAPER:
            f_n = (k @ d[..., None])[..., 0]
            h0 = second_derivatives(geometry, q0)
            kq = (
                kq0
                + f_n[..., 0, None, None] * h0[..., 0, :, :]
                + f_n[..., 1, None, None] * h0[..., 1, :, :]
            )
            k_theta[..., 0] = kq[..., 0, 0] + dq[..., 1] / dq[..., 0] * kq[..., 0, 1]
            k_theta[..., 1] = kq[..., 1, 1] + dq[..., 0] / dq[..., 1] * kq[..., 1, 0]
        elif method is Method.SECANT:
            j1 = jacobian(geometry, q0 + dq)
            tau = (np.swapaxes(j1, -1, -2) @ (k @ d[..., None]))[..., 0]
            k_theta[...] = tau / dq
            kq = kq0
        else:  # pragma: no cover - exhaustive over the enum
            raise ValueError(f"unknown method {method!r}")
    return JointStiffness(
        method=method,
        k_theta_nm_per_rad=k_theta,
        kq_nm_per_rad=kq,
        delta_q_rad=dq,
        reachable=ok,
        joint_motion_share=share,
    )
