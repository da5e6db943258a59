"""What a joint stiffness really gives at the endpoint (layer: backend mapper, pure numpy).

Achieved stiffness, reachability of the target by a diagonal joint stiffness, and the force
along a straight path from exact kinematics. Force sign convention: see
:mod:`backend.stiffness.target` (profiles report the force an outside agent must apply to hold
the endpoint, +K d for an ideal spring).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.arm import ArmGeometry, elbow_branch, forward_kinematics, inverse_kinematics, jacobian

FloatArray = NDArray[np.float64]

#: A joint torque law tau_nm(q_rad) of the motors, vectorised over (..., 2).
TorqueLaw = Callable[[FloatArray], FloatArray]


def achieved_stiffness(
    geometry: ArmGeometry, q0_rad: ArrayLike, k_theta_nm_per_rad: ArrayLike
) -> FloatArray:
    """K_ach = J^-T diag(k_theta) J^-1 at q0 (unloaded), N/m, shape (..., 2, 2)."""
    j_inv = np.linalg.inv(jacobian(geometry, q0_rad))
    kt = np.asarray(k_theta_nm_per_rad, dtype=np.float64)
    k_joint = kt[..., :, None] * np.eye(2)
    return np.swapaxes(j_inv, -1, -2) @ k_joint @ j_inv


def reachability_residual(geometry: ArmGeometry, q0_rad: ArrayLike, k_n_per_m: ArrayLike) -> float:
    """How far a diagonal joint stiffness is from rendering K exactly, dimensionless.

    A diagonal joint stiffness reproduces K iff j1^T K j2 = 0 (j_i the columns of J). Returns
    |j1^T K j2| / sqrt((j1^T K j1)(j2^T K j2)): 0 when exact, up to 1.
    """
    j = jacobian(geometry, q0_rad)
    kq = j.T @ np.asarray(k_n_per_m, dtype=np.float64) @ j
    return float(abs(kq[0, 1]) / np.sqrt(kq[0, 0] * kq[1, 1]))


@dataclass(frozen=True, slots=True)
class ForceProfile:
    """Endpoint force along a straight path through p0, from exact kinematics.

    Attributes:
        direction: unit direction u of the path in the base frame, shape (2,).
        s_m: signed displacement along u at each stop, shape (n,), metres.
        q_rad: joint angles at each stop, shape (n, 2).
        force_n: force that holds the endpoint at each stop, shape (n, 2), newtons.
        force_along_n: its component along u, shape (n,), newtons.
        k_plus_n_per_m: slope of a linear fit of force_along_n against s_m for s >= 0.
        k_minus_n_per_m: the same for s <= 0.
        k_designated_n_per_m: u^T K u, the target's stiffness along u.
    """

    direction: FloatArray
    s_m: FloatArray
    q_rad: FloatArray
    force_n: FloatArray
    force_along_n: FloatArray
    k_plus_n_per_m: float
    k_minus_n_per_m: float
    k_designated_n_per_m: float

    @property
    def asymmetry(self) -> float:
        """(k_plus - k_minus) / k_designated: the finite-displacement asymmetry, dimensionless."""
        return (self.k_plus_n_per_m - self.k_minus_n_per_m) / self.k_designated_n_per_m


def holding_force_n(geometry: ArmGeometry, q_rad: FloatArray, tau_nm: FloatArray) -> FloatArray:
    """Outside force that holds the endpoint still against motor torques: F = -J(q)^-T tau.

    Static equilibrium tau + J^T F = 0. Shapes (..., 2) in, (..., 2) out; newtons.
    """
    jt = np.swapaxes(jacobian(geometry, q_rad), -1, -2)
    return -np.asarray(np.linalg.solve(jt, tau_nm[..., None])[..., 0], dtype=np.float64)


def default_path_m(range_m: float = 0.030, step_m: float = 0.002) -> FloatArray:
    """Stops -range ... +range in steps of ``step_m`` (the paper: -30 ... +30 mm by 2 mm)."""
    if not (range_m > 0 and step_m > 0 and step_m <= range_m):
        raise ValueError("path range and step must be positive with step <= range")
    n = round(range_m / step_m)
    return np.linspace(-n * step_m, n * step_m, 2 * n + 1)


def _slope(s: FloatArray, f: FloatArray) -> float:
    if s.size < 2:
        return float("nan")
    return float(np.polyfit(s, f, 1)[0])


def force_profile(
    geometry: ArmGeometry,
    q0_rad: ArrayLike,
    k_n_per_m: ArrayLike,
    direction: ArrayLike,
    torque_law: TorqueLaw,
    *,
    s_m: FloatArray | None = None,
) -> ForceProfile:
    """Force needed to hold the endpoint at each stop p0 + s u under the motors' torque law.

    The motors apply tau(q); in static equilibrium with an outside force F on the endpoint,
    tau + J^T F = 0, so F = -J(q)^-T tau(q).

    Raises:
        OutsideWorkspaceError: a stop lies outside the reachable workspace.
    """
    q0 = np.asarray(q0_rad, dtype=np.float64)
    u = np.asarray(direction, dtype=np.float64)
    norm = float(np.hypot(u[0], u[1]))
    if not norm > 0.0:
        raise ValueError("the path direction must be a non-zero vector")
    u = u / norm
    s = default_path_m() if s_m is None else np.asarray(s_m, dtype=np.float64)
    p = forward_kinematics(geometry, q0) + s[:, None] * u
    q = inverse_kinematics(geometry, p, branch=int(elbow_branch(q0)), q_near_rad=q0)
    tau = torque_law(q)
    force = holding_force_n(geometry, q, tau)
    along = force @ u
    k = np.asarray(k_n_per_m, dtype=np.float64)
    return ForceProfile(
        direction=u,
        s_m=s,
        q_rad=q,
        force_n=force,
        force_along_n=along,
        k_plus_n_per_m=_slope(s[s >= 0], along[s >= 0]),
        k_minus_n_per_m=_slope(s[s <= 0], along[s <= 0]),
        k_designated_n_per_m=float(u @ k @ u),
    )
