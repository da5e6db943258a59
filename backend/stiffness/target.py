"""Cartesian stiffness targets and ellipses (layer: backend mapper, pure numpy).

A target is a symmetric positive-definite 2x2 matrix K = [[k_x, k_xy], [k_xy, k_y]] in N/m,
about the reference point p0. Sign convention (written once): the restoring force the arm
applies on the endpoint is F = -K (p - p0); the force an outside agent (the patient's hand, the
validation rig) must apply to hold the endpoint at p is +K (p - p0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class StiffnessTargetError(ValueError):
    """A stiffness target is not a finite symmetric positive-definite matrix."""


@dataclass(frozen=True, slots=True)
class Ellipse:
    """Principal decomposition of a 2x2 stiffness.

    Attributes:
        k_major_n_per_m: the larger principal stiffness, N/m.
        k_minor_n_per_m: the smaller principal stiffness, N/m.
        angle_rad: angle of the major axis from +X, counter-clockwise, in (-pi/2, pi/2].
    """

    k_major_n_per_m: float
    k_minor_n_per_m: float
    angle_rad: float


def stiffness_matrix(kx_n_per_m: float, ky_n_per_m: float, kxy_n_per_m: float = 0.0) -> FloatArray:
    """Build and validate K = [[k_x, k_xy], [k_xy, k_y]] (N/m).

    Raises:
        StiffnessTargetError: a value is not finite, or K is not positive definite.
    """
    values = {"kx_n_per_m": kx_n_per_m, "ky_n_per_m": ky_n_per_m, "kxy_n_per_m": kxy_n_per_m}
    for name, value in values.items():
        if not math.isfinite(value):
            raise StiffnessTargetError(f"{name} must be a finite number, got {value}")
    if kx_n_per_m <= 0.0 or ky_n_per_m <= 0.0:
        raise StiffnessTargetError(
            f"k_x and k_y must be positive, got k_x = {kx_n_per_m} N/m, k_y = {ky_n_per_m} N/m"
        )
    det = kx_n_per_m * ky_n_per_m - kxy_n_per_m * kxy_n_per_m
    if det <= 0.0:
        raise StiffnessTargetError(
            f"the stiffness matrix is not positive definite: k_x k_y - k_xy^2 = {det:.6g} (N/m)^2 "
            f"must be > 0 (|k_xy| must be below sqrt(k_x k_y) = "
            f"{math.sqrt(kx_n_per_m * ky_n_per_m):.6g} N/m)"
        )
    return np.array([[kx_n_per_m, kxy_n_per_m], [kxy_n_per_m, ky_n_per_m]])


def stiffness_from_ellipse(
    k_major_n_per_m: float, k_minor_n_per_m: float, angle_rad: float
) -> FloatArray:
    """K = R diag(k_major, k_minor) R^T with R the rotation by ``angle_rad`` (N/m)."""
    for name, value in (
        ("k_major_n_per_m", k_major_n_per_m),
        ("k_minor_n_per_m", k_minor_n_per_m),
        ("angle_rad", angle_rad),
    ):
        if not math.isfinite(value):
            raise StiffnessTargetError(f"{name} must be a finite number, got {value}")
    if k_major_n_per_m <= 0.0 or k_minor_n_per_m <= 0.0:
        raise StiffnessTargetError("principal stiffnesses must be positive")
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    r = np.array([[c, -s], [s, c]])
    k: FloatArray = r @ np.diag([k_major_n_per_m, k_minor_n_per_m]) @ r.T
    return 0.5 * (k + k.T)


def validate_stiffness(k_n_per_m: FloatArray) -> FloatArray:
    """Check that ``k_n_per_m`` (2x2, N/m) is finite, symmetric and positive definite."""
    k = np.asarray(k_n_per_m, dtype=np.float64)
    if k.shape != (2, 2):
        raise StiffnessTargetError(f"a stiffness must be a 2x2 matrix, got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise StiffnessTargetError("a stiffness must be finite")
    if abs(k[0, 1] - k[1, 0]) > 1e-9 * max(1.0, float(np.abs(k).max())):
        raise StiffnessTargetError("a stiffness must be symmetric (k_xy = k_yx)")
    return stiffness_matrix(float(k[0, 0]), float(k[1, 1]), float(k[0, 1]))


def ellipse_of(k_n_per_m: FloatArray) -> Ellipse:
    """Principal stiffnesses and major-axis angle of a symmetric 2x2 stiffness (N/m).

    Works for any symmetric matrix (an achieved stiffness may be indefinite, in which case the
    minor value is negative).
    """
    k = np.asarray(k_n_per_m, dtype=np.float64)
    a, b, c = float(k[0, 0]), 0.5 * float(k[0, 1] + k[1, 0]), float(k[1, 1])
    mean = 0.5 * (a + c)
    radius = math.hypot(0.5 * (a - c), b)
    angle = 0.5 * math.atan2(2.0 * b, a - c)
    if angle <= -math.pi / 2:
        angle += math.pi
    return Ellipse(k_major_n_per_m=mean + radius, k_minor_n_per_m=mean - radius, angle_rad=angle)


def directional_stiffness(k_n_per_m: FloatArray, u: FloatArray) -> FloatArray:
    """u^T K u for unit direction(s) ``u`` of shape (..., 2); N/m, shape (...,)."""
    uu = np.asarray(u, dtype=np.float64)
    return np.einsum("...i,ij,...j->...", uu, np.asarray(k_n_per_m), uu)


def worst_directional_error(k_target_n_per_m: FloatArray, k_achieved_n_per_m: FloatArray) -> float:
    """Largest relative error of the directional stiffness over all directions.

    max_u |u^T K_ach u - u^T K u| / (u^T K u). The extremes of the Rayleigh quotient
    (u^T K_ach u)/(u^T K u) are the eigenvalues of K^-1 K_ach, so this is exact, not sampled.
    """
    k = np.asarray(k_target_n_per_m, dtype=np.float64)
    ka = np.asarray(k_achieved_n_per_m, dtype=np.float64)
    ka = 0.5 * (ka + ka.T)
    eig = np.linalg.eigvals(np.linalg.solve(k, ka)).real
    return float(np.max(np.abs(eig - 1.0)))
