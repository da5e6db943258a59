"""Workspace maps of the joint-stiffness ratio (the paper's Figs. 2-5). Layer: backend mapper.

Vectorised over the whole theta1 x theta2 grid: no per-point Python loop (the command-path
evaluation runs in blocks of grid rows to bound its memory). The worst-direction error is the
command path's (:mod:`backend.stiffness.command_path`) at the map's displacement amplitude, and
"infeasible" is the envelope check the single-prescription mapper runs
(:mod:`backend.stiffness.envelope`), on fewer sampled directions.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.stiffness.command_path import directional_stiffness_at, static_law
from backend.stiffness.envelope import EnvelopeShape, check_envelope
from backend.stiffness.hybrid import damping_from_stiffness
from backend.stiffness.limits import AK70_10, ClinicCaps, MotorLimits
from backend.stiffness.methods import Method, joint_stiffness
from backend.stiffness.runtime_limits import RuntimeLimits
from backend.stiffness.target import validate_stiffness
from backend.stiffness.wire import DEFAULT_GRID, CommandGrid
from hardware.arm import ArmGeometry, jacobian, singularity_margin_rad, within_joint_limits

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class Axis(enum.StrEnum):
    """Direction of the predicted endpoint displacement."""

    X = "x"
    Y = "y"


@dataclass(frozen=True, slots=True)
class WorkspaceMap:
    """Joint stiffness over a grid of reference poses, for one method and one axis.

    Attributes:
        method: the mapping method.
        axis: displacement axis (the ratio is taken to k_x for X, to k_y for Y).
        displacement_m: magnitude of the predicted displacement, metres.
        theta1_rad: grid of theta1 values, shape (n1,).
        theta2_rad: grid of theta2 values, shape (n2,).
        k_theta_nm_per_rad: joint stiffnesses, shape (n1, n2, 2); NaN where undefined.
        ratio_per_m2: k_theta / k_axis, shape (n1, n2, 2), (N m/rad)/(N/m) = m^2/rad.
        worst_error: worst-direction relative error of the stiffness through the command path
            at the map's displacement amplitude, shape (n1, n2).
        singular: within the clinic's singularity margin, shape (n1, n2).
        unreachable: p0 + d outside the workspace or outside the joint limits, shape (n1, n2).
        infeasible: any actuator or guard limit violated (includes singular and unreachable),
            over the envelope (radius: the displacement) as the mapper checks it.
        worst_error_ideal: the same error without the protocol, unloaded, at q0 (the diagonal
            gains' for ``paper``/``secant``; zero for ``hybrid``'s law), shape (n1, n2).
    """

    method: Method
    axis: Axis
    displacement_m: float
    theta1_rad: FloatArray
    theta2_rad: FloatArray
    k_theta_nm_per_rad: FloatArray
    ratio_per_m2: FloatArray
    worst_error: FloatArray
    singular: BoolArray
    unreachable: BoolArray
    infeasible: BoolArray
    worst_error_ideal: FloatArray


def grid_over_limits(geometry: ArmGeometry, step_rad: float) -> tuple[FloatArray, FloatArray]:
    """theta1 and theta2 grids covering the joint limits with the given step (radians)."""
    if not (math.isfinite(step_rad) and step_rad > 0):
        raise ValueError("the grid step must be a positive number of radians")
    axes: list[FloatArray] = []
    for lo, hi in zip(geometry.q_min_rad, geometry.q_max_rad, strict=True):
        n = math.floor((hi - lo) / step_rad + 1e-9) + 1
        axes.append(lo + step_rad * np.arange(n, dtype=np.float64))
    return axes[0], axes[1]


def _inv2(m: FloatArray) -> FloatArray:
    """Closed-form inverse of a stack of 2x2 matrices (faster than np.linalg.inv on stacks)."""
    det = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
    out = np.empty_like(m)
    out[..., 0, 0] = m[..., 1, 1] / det
    out[..., 0, 1] = -m[..., 0, 1] / det
    out[..., 1, 0] = -m[..., 1, 0] / det
    out[..., 1, 1] = m[..., 0, 0] / det
    return out


def worst_error_grid(k_n_per_m: FloatArray, k_ach_n_per_m: FloatArray) -> FloatArray:
    """Vectorised worst directional error: max |eig(K^-1 K_ach) - 1| for 2x2 stacks."""
    m = np.linalg.inv(k_n_per_m) @ k_ach_n_per_m
    half_tr = 0.5 * (m[..., 0, 0] + m[..., 1, 1])
    det = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
    disc = np.sqrt(np.maximum(half_tr * half_tr - det, 0.0))
    return np.maximum(np.abs(half_tr + disc - 1.0), np.abs(half_tr - disc - 1.0))


def workspace_map(
    geometry: ArmGeometry,
    method: Method,
    *,
    kx_n_per_m: float,
    ky_n_per_m: float,
    kxy_n_per_m: float = 0.0,
    axis: Axis = Axis.X,
    displacement_m: float = 0.030,
    theta1_rad: FloatArray,
    theta2_rad: FloatArray,
    motors: tuple[MotorLimits, MotorLimits] = (AK70_10, AK70_10),
    caps: ClinicCaps | None = None,
    grid: CommandGrid = DEFAULT_GRID,
    limits: RuntimeLimits | None = None,
    n_directions: int = 12,
) -> WorkspaceMap:
    """Compute the joint stiffness over the grid theta1 x theta2 (``ij`` indexing)."""
    caps = caps or ClinicCaps()
    limits = limits or RuntimeLimits.of(geometry, motors, caps)
    if not (math.isfinite(displacement_m) and displacement_m > 0):
        raise ValueError("displacement_m must be a positive number of metres")
    k = validate_stiffness(
        np.array([[kx_n_per_m, kxy_n_per_m], [kxy_n_per_m, ky_n_per_m]], dtype=np.float64)
    )
    t1 = np.asarray(theta1_rad, dtype=np.float64)
    t2 = np.asarray(theta2_rad, dtype=np.float64)
    q0 = np.stack(np.meshgrid(t1, t2, indexing="ij"), axis=-1)
    d = np.array([displacement_m, 0.0]) if axis is Axis.X else np.array([0.0, displacement_m])
    k_axis = kx_n_per_m if axis is Axis.X else ky_n_per_m
    margin = singularity_margin_rad(q0)
    singular = margin < caps.min_singularity_margin_rad
    # Keep the exactly singular poses out of the linear algebra; they are masked anyway.
    q_safe = np.where((margin < 1e-9)[..., None], q0 + np.array([1e-3, 0.0]), q0)
    res = joint_stiffness(geometry, q_safe, k, d, method)
    kt = res.k_theta_nm_per_rad
    q1 = q_safe + res.delta_q_rad
    unreachable = ~res.reachable | ~within_joint_limits(geometry, np.nan_to_num(q1, nan=1e3))
    j_inv = _inv2(jacobian(geometry, q_safe))
    with np.errstate(invalid="ignore"):
        # J^-T diag(k) J^-1, element by element: sum_a k_a Jinv[a, i] Jinv[a, j].
        k_ach = np.einsum("...a,...ai,...aj->...ij", kt, j_inv, j_inv)
        worst = worst_error_grid(k, np.nan_to_num(k_ach, nan=0.0))
    worst = np.where(np.all(np.isfinite(kt), axis=-1), worst, np.nan)
    if method is Method.HYBRID:
        worst = np.where(np.isnan(worst), np.nan, 0.0)
    kp_max = np.array([m.kp_max_nm_per_rad for m in motors])
    if caps.kp_max_nm_per_rad is not None:
        kp_max = np.minimum(kp_max, caps.kp_max_nm_per_rad)
    with np.errstate(invalid="ignore"):
        bad_gain = ~np.all(np.isfinite(kt) & (kt >= 0.0) & (kt <= kp_max), axis=-1)
        bad_share = (
            np.zeros_like(singular)
            if method is Method.HYBRID
            else np.any(~(res.joint_motion_share >= caps.min_joint_motion_share), axis=-1)
        )
    usable = ~(singular | unreachable) & np.all(np.isfinite(kt), axis=-1)
    command_worst, envelope_ok = _command_path_grid(
        geometry, grid, limits, method, k, q_safe, kt, d, displacement_m, usable, caps, n_directions
    )
    worst_ideal = worst
    worst = np.where(np.all(np.isfinite(kt), axis=-1), command_worst, np.nan)
    infeasible = singular | unreachable | bad_gain | bad_share | ~envelope_ok
    # (the envelope check also covers the gains: the supervisor checks them every cycle)
    kt = np.where((singular | unreachable)[..., None], np.nan, kt)
    return WorkspaceMap(
        method=method,
        axis=axis,
        displacement_m=displacement_m,
        theta1_rad=t1,
        theta2_rad=t2,
        k_theta_nm_per_rad=kt,
        ratio_per_m2=kt / k_axis,
        worst_error=np.where(singular | unreachable, np.nan, worst),
        singular=singular,
        unreachable=unreachable,
        infeasible=infeasible,
        worst_error_ideal=np.where(singular | unreachable, np.nan, worst_ideal),
    )


#: Poses per block of the command-path evaluation (bounds its memory to some tens of MB).
_BLOCK_POSES = 600


def _command_path_grid(
    geometry: ArmGeometry,
    grid: CommandGrid,
    limits: RuntimeLimits,
    method: Method,
    k: FloatArray,
    q0: FloatArray,
    kt: FloatArray,
    d: FloatArray,
    amplitude_m: float,
    usable: BoolArray,
    caps: ClinicCaps,
    n_directions: int,
) -> tuple[FloatArray, BoolArray]:
    """Command-path worst error and envelope verdict on the usable poses (NaN / False else)."""
    worst = np.full(usable.shape, np.nan)
    ok = np.zeros(usable.shape, dtype=bool)
    idx = np.argwhere(usable)
    for start in range(0, len(idx), _BLOCK_POSES):
        block = idx[start : start + _BLOCK_POSES]
        q_b = q0[block[:, 0], block[:, 1]]
        kt_b = kt[block[:, 0], block[:, 1]]
        kd_b = damping_from_stiffness(kt_b)
        law = static_law(
            geometry, grid, method, k, q_b[:, None, :], kt_b[:, None, :], kd_b[:, None, :]
        )
        ds = directional_stiffness_at(geometry, law, q_b, k, amplitude_m, n_directions=n_directions)
        env = check_envelope(
            geometry,
            grid,
            limits,
            method,
            k,
            q_b,
            kt_b,
            kd_b,
            amplitude_m,
            shape=EnvelopeShape.default_for(method),
            d_m=d,
            min_singularity_margin_rad=caps.min_singularity_margin_rad,
            n_directions=16,
            n_radii=3,
        )
        worst[block[:, 0], block[:, 1]] = ds.worst_error
        ok[block[:, 0], block[:, 1]] = env.ok
    return worst, ok
