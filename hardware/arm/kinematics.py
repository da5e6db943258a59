"""Forward and inverse kinematics of the planar arm (layer: hardware, pure numpy).

Every function works on one pose or on an array of poses: joint angles ``q_rad`` have shape
``(..., 2)`` holding (theta1, theta2) and endpoint positions ``p_m`` have shape ``(..., 2)``
holding (x, y) in the base frame. See :mod:`hardware.arm.geometry` for the conventions.

    >>> import numpy as np
    >>> from hardware.arm import DEFAULT_GEOMETRY as g, forward_kinematics
    >>> forward_kinematics(g, np.array([0.0, 0.0])).round(3).tolist()
    [0.275, 0.24]
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hardware.arm.errors import JointLimitError, OutsideWorkspaceError, SingularPoseError
from hardware.arm.geometry import ArmGeometry

FloatArray = NDArray[np.float64]
Branch = Literal[1, -1]

#: Tolerance on cos(elbow) when a point lies on the boundary of the annulus.
_ANNULUS_TOL = 1e-12


def _as_pose_array(values: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 0 or arr.shape[-1] != 2:
        raise ValueError(f"{name} must have shape (..., 2), got {arr.shape}")
    return arr


def forward_kinematics(geometry: ArmGeometry, q_rad: ArrayLike) -> FloatArray:
    """Endpoint position p = (l1 cos t1 - l2 sin t2, l1 sin t1 + l2 cos t2).

    Args:
        geometry: the arm.
        q_rad: joint angles (theta1, theta2), shape (..., 2), radians.

    Returns:
        Endpoint position (x, y) in the base frame, shape (..., 2), metres.
    """
    q = _as_pose_array(q_rad, "q_rad")
    t1, t2 = q[..., 0], q[..., 1]
    out = np.empty(q.shape)
    out[..., 0] = geometry.l1_m * np.cos(t1) - geometry.l2_m * np.sin(t2)
    out[..., 1] = geometry.l1_m * np.sin(t1) + geometry.l2_m * np.cos(t2)
    return out


def jacobian(geometry: ArmGeometry, q_rad: ArrayLike) -> FloatArray:
    """Jacobian J = dp/dq = [[-l1 sin t1, -l2 cos t2], [l1 cos t1, -l2 sin t2]].

    Returns:
        Shape (..., 2, 2), metres per radian; ``J[..., i, a]`` = d p_i / d q_a.
    """
    q = _as_pose_array(q_rad, "q_rad")
    s1, c1 = np.sin(q[..., 0]), np.cos(q[..., 0])
    s2, c2 = np.sin(q[..., 1]), np.cos(q[..., 1])
    l1, l2 = geometry.l1_m, geometry.l2_m
    out = np.empty((*q.shape[:-1], 2, 2))
    out[..., 0, 0] = -l1 * s1
    out[..., 0, 1] = -l2 * c2
    out[..., 1, 0] = l1 * c1
    out[..., 1, 1] = -l2 * s2
    return out


def second_derivatives(geometry: ArmGeometry, q_rad: ArrayLike) -> FloatArray:
    """Second derivatives of the forward kinematics.

    x and y are separable in theta1 and theta2, so every mixed derivative is zero.

    Returns:
        ``H`` of shape (..., 2, 2, 2), metres per radian squared, with
        ``H[..., i, a, b]`` = d^2 p_i / (d q_a d q_b).
    """
    q = _as_pose_array(q_rad, "q_rad")
    s1, c1 = np.sin(q[..., 0]), np.cos(q[..., 0])
    s2, c2 = np.sin(q[..., 1]), np.cos(q[..., 1])
    l1, l2 = geometry.l1_m, geometry.l2_m
    out = np.zeros((*q.shape[:-1], 2, 2, 2))
    out[..., 0, 0, 0] = -l1 * c1
    out[..., 1, 0, 0] = -l1 * s1
    out[..., 0, 1, 1] = l2 * s2
    out[..., 1, 1, 1] = -l2 * c2
    return out


def jacobian_determinant(geometry: ArmGeometry, q_rad: ArrayLike) -> FloatArray:
    """det J = l1 l2 cos(theta1 - theta2), m^2/rad^2; zero when the links are aligned or folded."""
    q = _as_pose_array(q_rad, "q_rad")
    return geometry.l1_m * geometry.l2_m * np.cos(q[..., 0] - q[..., 1])


def singularity_margin_rad(q_rad: ArrayLike) -> FloatArray:
    """Angular distance from the singular set theta1 - theta2 = +-90 deg (mod 180 deg), radians.

    Equals ``arcsin(|cos(theta1 - theta2)|)``: pi/2 with perpendicular links, 0 at a singularity.
    """
    q = _as_pose_array(q_rad, "q_rad")
    return np.arcsin(np.minimum(np.abs(np.cos(q[..., 0] - q[..., 1])), 1.0))


def elbow_branch(q_rad: ArrayLike) -> NDArray[np.int8]:
    """Which inverse-kinematics branch a pose is on: +1 where det J > 0, -1 where det J < 0."""
    q = _as_pose_array(q_rad, "q_rad")
    return np.where(np.cos(q[..., 0] - q[..., 1]) >= 0.0, 1, -1).astype(np.int8)


def inverse_kinematics_masked(
    geometry: ArmGeometry,
    p_m: ArrayLike,
    *,
    branch: int | ArrayLike = 1,
    q_near_rad: ArrayLike | None = None,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Closed-form inverse kinematics that never raises for unreachable points.

    Args:
        geometry: the arm.
        p_m: endpoint positions, shape (..., 2), metres.
        branch: +1 or -1 (scalar or broadcastable array): the sign of cos(theta1 - theta2).
        q_near_rad: optional poses, shape broadcastable to (..., 2); each solution's angles are
            shifted by whole turns to lie nearest to it.

    Returns:
        ``(q_rad, reachable)``: joint angles of shape (..., 2) (NaN where unreachable) and a
        boolean mask of shape (...,).
    """
    p = _as_pose_array(p_m, "p_m")
    l1, l2 = geometry.l1_m, geometry.l2_m
    x, y = p[..., 0], p[..., 1]
    r2 = x * x + y * y
    c = (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    reachable = np.abs(c) <= 1.0 + _ANNULUS_TOL
    c = np.minimum(np.maximum(c, -1.0), 1.0)
    s = np.asarray(branch, dtype=np.float64) * np.sqrt(1.0 - c * c)
    t1 = np.arctan2(y, x) - np.arctan2(l2 * s, l1 + l2 * c)
    q = np.empty((*np.broadcast_shapes(np.shape(t1), np.shape(s)), 2))
    q[..., 0] = t1
    q[..., 1] = t1 + np.arctan2(s, c) - 0.5 * np.pi
    if q_near_rad is None:
        q = np.mod(q + np.pi, 2.0 * np.pi) - np.pi
    else:
        near = np.asarray(q_near_rad, dtype=np.float64)
        q = q + 2.0 * np.pi * np.round((near - q) / (2.0 * np.pi))
    q = np.where(reachable[..., None], q, np.nan)
    return q, reachable


def inverse_kinematics(
    geometry: ArmGeometry,
    p_m: ArrayLike,
    *,
    branch: int | None = None,
    q_near_rad: ArrayLike | None = None,
) -> FloatArray:
    """Closed-form inverse kinematics on a chosen elbow branch.

    Args:
        geometry: the arm.
        p_m: endpoint positions, shape (..., 2), metres.
        branch: +1 or -1, the sign of cos(theta1 - theta2). If omitted, the branch of
            ``q_near_rad`` is used (the solution continuous with that pose), else +1.
        q_near_rad: optional poses the solutions should be continuous with.

    Returns:
        Joint angles (theta1, theta2), shape (..., 2), radians.

    Raises:
        OutsideWorkspaceError: a point lies outside the annulus |l1 - l2| <= r <= l1 + l2.
    """
    p = _as_pose_array(p_m, "p_m")
    if not np.all(np.isfinite(p)):
        raise ValueError("p_m must be finite")
    if branch is None:
        chosen: int | NDArray[np.int8] = (
            1 if q_near_rad is None else elbow_branch(np.asarray(q_near_rad, dtype=np.float64))
        )
    elif branch in (1, -1):
        chosen = branch
    else:
        raise ValueError(f"branch must be +1 or -1, got {branch}")
    q, reachable = inverse_kinematics_masked(geometry, p, branch=chosen, q_near_rad=q_near_rad)
    if not np.all(reachable):
        bad = p[~reachable].reshape(-1, 2)[0]
        r_m = float(np.hypot(bad[0], bad[1]))
        raise OutsideWorkspaceError(
            f"endpoint ({bad[0]:.4f}, {bad[1]:.4f}) m is at r = {r_m:.4f} m, outside the reachable "
            f"annulus {geometry.r_min_m:.4f} m <= r <= {geometry.r_max_m:.4f} m"
        )
    return q


def within_joint_limits(geometry: ArmGeometry, q_rad: ArrayLike) -> NDArray[np.bool_]:
    """True where both joint angles lie within the configured limits; shape (...,)."""
    q = _as_pose_array(q_rad, "q_rad")
    lo = np.asarray(geometry.q_min_rad)
    hi = np.asarray(geometry.q_max_rad)
    return np.all((q >= lo) & (q <= hi), axis=-1)


def check_joint_limits(geometry: ArmGeometry, q_rad: ArrayLike) -> None:
    """Raise :class:`JointLimitError` if any pose lies outside the joint limits."""
    q = _as_pose_array(q_rad, "q_rad")
    ok = within_joint_limits(geometry, q)
    if not np.all(ok):
        bad = np.degrees(q[~ok].reshape(-1, 2)[0])
        lo, hi = np.degrees(geometry.q_min_rad), np.degrees(geometry.q_max_rad)
        raise JointLimitError(
            f"pose ({bad[0]:.2f}, {bad[1]:.2f}) deg is outside the joint limits "
            f"theta1 in [{lo[0]:.1f}, {hi[0]:.1f}] deg, theta2 in [{lo[1]:.1f}, {hi[1]:.1f}] deg"
        )


def check_not_singular(q_rad: ArrayLike, *, min_margin_rad: float) -> None:
    """Raise :class:`SingularPoseError` if a pose is within ``min_margin_rad`` of a singularity."""
    q = _as_pose_array(q_rad, "q_rad")
    margin = singularity_margin_rad(q)
    if np.any(margin < min_margin_rad):
        idx = np.unravel_index(int(np.argmin(margin)), margin.shape) if margin.ndim else ()
        worst = float(margin[idx])
        pose = np.degrees(q[idx])
        raise SingularPoseError(
            f"pose ({pose[0]:.2f}, {pose[1]:.2f}) deg is {np.degrees(worst):.2f} deg from the "
            f"singularity theta1 - theta2 = +-90 deg (minimum {np.degrees(min_margin_rad):.2f} deg)"
        )
