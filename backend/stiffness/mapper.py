"""One prescription, mapped and checked (layer: backend mapper, pure numpy).

:func:`map_stiffness` is the mapper's front door: target + pose + method in, the joint gains,
what the endpoint will really feel, and whether the actuators and caps allow it, out.

"What the endpoint will really feel" is the command path's (:mod:`backend.stiffness.
command_path`): the law the control process runs, through the protocol's quantisation, at a
small and a large amplitude and at the envelope. "Whether it is allowed" is the control
process's own per-cycle checks at every point of the envelope (:mod:`backend.stiffness.
envelope`), plus the mapper's own guards (gains, joint motion share, caps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.stiffness.analysis import (
    ForceProfile,
    TorqueLaw,
    achieved_stiffness,
    default_path_m,
    force_profile,
    holding_force_n,
    reachability_residual,
)
from backend.stiffness.command_path import (
    REPORTED_AMPLITUDES_M,
    CommandPathAccuracy,
    command_path_accuracy,
)
from backend.stiffness.envelope import (
    DEFAULT_PUSH_SPEED_M_PER_S,
    EnvelopeCheck,
    EnvelopeShape,
    check_envelope,
    envelope_violations,
)
from backend.stiffness.feasibility import FeasibilityInputs, check_feasibility
from backend.stiffness.hybrid import damping_from_stiffness, hybrid_feedforward_nm
from backend.stiffness.limits import AK70_10, ClinicCaps, LimitKind, MotorLimits, Violation
from backend.stiffness.methods import JointStiffness, Method, joint_stiffness
from backend.stiffness.runtime_limits import RuntimeLimits
from backend.stiffness.target import (
    Ellipse,
    ellipse_of,
    validate_stiffness,
    worst_directional_error,
)
from backend.stiffness.wire import DEFAULT_GRID, CommandGrid, vernier_friendly_kd
from hardware.arm import (
    ArmGeometry,
    OutsideWorkspaceError,
    SingularPoseError,
    forward_kinematics,
    singularity_margin_rad,
)

FloatArray = NDArray[np.float64]

#: Below this distance from the singularity J cannot be inverted meaningfully: an error, not a
#: feasibility verdict.
_SINGULAR_EPS_RAD = 1e-6


@dataclass(frozen=True, slots=True)
class MappingResult:
    """A mapped prescription (single pose). Arrays are SI; see field names for units.

    Attributes:
        method: the method used.
        q0_rad: reference configuration (2,).
        p0_m: reference endpoint position (2,), base frame.
        d_m: predicted endpoint displacement (2,).
        k_target_n_per_m: requested Cartesian stiffness (2, 2).
        joint: the method's joint stiffnesses, K_q and predicted joint displacement.
        kd_nms_per_rad: damping gains (2,).
        k_achieved_n_per_m: the endpoint stiffness the patient feels through the command path
            (2, 2): the fit at the amplitude of ``accuracy.worst`` (the worst of the reported
            amplitudes); NaN when the gains are undefined.
        k_gains_only_n_per_m: endpoint stiffness of the diagonal gains alone (2, 2) (for
            ``hybrid``: what the patient feels if the feed-forward stops).
        requested_ellipse / achieved_ellipse: principal decompositions.
        worst_error: worst-direction relative error through the command path, the worst over
            the reported amplitudes (inf when the gains are undefined or a direction leaves
            the workspace).
        reachability_residual: |j1^T K j2| / sqrt(...) (0: diagonal gains can be exact).
        profile: force along the path through p0 in the direction of d (the law without the
            protocol: the finite-displacement asymmetry of the mathematics).
        violations: every violated limit (empty when feasible).
        k_ideal_n_per_m: the stiffness of the law without the protocol, unloaded, at q0
            (2, 2): for ``hybrid`` the target; else J^-T diag(k_theta) J^-1.
        worst_error_ideal: its worst relative directional error (exact, eigenvalues).
        accuracy: the command path's achieved stiffness, error and quantisation floor per
            amplitude (None when the gains are undefined).
        envelope_m: the largest displacement the prescription must render in any direction.
        envelope: the worst values over the envelope (None when the gains are undefined).
    """

    method: Method
    q0_rad: FloatArray
    p0_m: FloatArray
    d_m: FloatArray
    k_target_n_per_m: FloatArray
    joint: JointStiffness
    kd_nms_per_rad: FloatArray
    k_achieved_n_per_m: FloatArray
    k_gains_only_n_per_m: FloatArray
    requested_ellipse: Ellipse
    achieved_ellipse: Ellipse | None
    worst_error: float
    reachability_residual: float
    profile: ForceProfile
    violations: list[Violation]
    k_ideal_n_per_m: FloatArray
    worst_error_ideal: float
    accuracy: CommandPathAccuracy | None
    envelope_m: float
    envelope: EnvelopeCheck | None

    @property
    def feasible(self) -> bool:
        """True when no limit is violated."""
        return not self.violations

    @property
    def k_theta_nm_per_rad(self) -> FloatArray:
        """The diagonal joint stiffnesses to command as Kp, shape (2,)."""
        return self.joint.k_theta_nm_per_rad


def torque_law(
    geometry: ArmGeometry,
    result_method: Method,
    k_n_per_m: FloatArray,
    q0: FloatArray,
    k_theta: FloatArray,
) -> TorqueLaw:
    """The motors' torque tau(q) (quasi-static, no velocity) under a method's gains, N m."""
    if result_method is Method.HYBRID:
        return lambda q: (
            k_theta * (q0 - q) + hybrid_feedforward_nm(geometry, k_n_per_m, q0, k_theta, q)
        )
    return lambda q: k_theta * (q0 - q)


def _validate_inputs(q0_rad: ArrayLike, d_m: ArrayLike) -> tuple[FloatArray, FloatArray]:
    q0 = np.asarray(q0_rad, dtype=np.float64)
    d = np.asarray(d_m, dtype=np.float64)
    if q0.shape != (2,) or d.shape != (2,):
        raise ValueError("q0_rad and d_m must each hold two numbers")
    if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(d))):
        raise ValueError("q0_rad and d_m must be finite")
    if not float(np.hypot(d[0], d[1])) > 0.0:
        raise ValueError("the predicted displacement d_m must not be zero")
    margin = float(singularity_margin_rad(q0))
    if margin < _SINGULAR_EPS_RAD:
        raise SingularPoseError(
            f"pose ({math.degrees(q0[0]):.2f}, {math.degrees(q0[1]):.2f}) deg is singular "
            "(links aligned or folded): no stiffness can be mapped there"
        )
    return q0, d


def map_stiffness(
    geometry: ArmGeometry,
    q0_rad: ArrayLike,
    k_n_per_m: ArrayLike,
    d_m: ArrayLike,
    method: Method,
    *,
    kd_nms_per_rad: ArrayLike | None = None,
    motors: tuple[MotorLimits, MotorLimits] = (AK70_10, AK70_10),
    caps: ClinicCaps | None = None,
    path_s_m: FloatArray | None = None,
    grid: CommandGrid = DEFAULT_GRID,
    envelope_m: float | None = None,
    envelope_shape: EnvelopeShape | None = None,
    limits: RuntimeLimits | None = None,
    push_speed_m_per_s: float = DEFAULT_PUSH_SPEED_M_PER_S,
) -> MappingResult:
    """Map, analyse and check one prescription.

    Args:
        geometry: the arm.
        q0_rad: reference configuration (theta1, theta2), radians.
        k_n_per_m: target stiffness, 2x2 SPD, N/m.
        d_m: predicted endpoint displacement (for ``paper``/``secant``; for ``hybrid`` only the
            direction of the reported force profile), metres.
        method: the mapping.
        kd_nms_per_rad: damping gains; default from the stiffness (see
            :func:`backend.stiffness.hybrid.damping_from_stiffness`; for ``hybrid`` moved by
            at most a few hundredths of N m s/rad to a Kd the law's vernier works well with:
            :func:`backend.stiffness.wire.vernier_friendly_kd`).
        motors: the two actuators' limits.
        caps: clinic caps and guards.
        path_s_m: stops along the force profile, metres (default -30 ... +30 mm by 2 mm).
        grid: the protocol's quantisation (motor model, calibration, loop rate).
        envelope_m: the largest displacement to render in any direction, m (default: the
            length of ``d_m``).
        envelope_shape: which directions (default :meth:`EnvelopeShape.default_for` the
            method).
        limits: the control process's run-time limits (default: built from ``motors``,
            ``caps`` and the geometry, as the service builds them for the control process).
        push_speed_m_per_s: the endpoint speed of a push the torque check allows for, m/s.

    Raises:
        ValueError: bad arguments (not finite, wrong shape, zero displacement, bad target).
        SingularPoseError: q0 is singular.
        OutsideWorkspaceError: p0 + d or a stop of the path is unreachable.
    """
    caps = caps or ClinicCaps()
    q0, d = _validate_inputs(q0_rad, d_m)
    k = validate_stiffness(np.asarray(k_n_per_m, dtype=np.float64))
    joint = joint_stiffness(geometry, q0, k, d, method)
    if not bool(joint.reachable):
        p1 = forward_kinematics(geometry, q0) + d
        raise OutsideWorkspaceError(
            f"the predicted endpoint (x {100 * p1[0]:.1f} cm, y {100 * p1[1]:.1f} cm) is "
            f"outside the workspace (the arm reaches {100 * geometry.r_min_m:.1f} to "
            f"{100 * geometry.r_max_m:.1f} cm from its base)"
        )
    k_theta = joint.k_theta_nm_per_rad
    finite = bool(np.all(np.isfinite(k_theta)))
    if kd_nms_per_rad is not None:
        kd = np.asarray(kd_nms_per_rad, dtype=np.float64)
    elif method is Method.HYBRID and finite:
        kd = vernier_friendly_kd(grid, damping_from_stiffness(k_theta))
    else:
        kd = damping_from_stiffness(k_theta)
    if kd.shape != (2,) or not np.all(np.isfinite(kd)):
        raise ValueError("kd_nms_per_rad must hold two finite numbers")
    envelope = float(np.hypot(d[0], d[1])) if envelope_m is None else float(envelope_m)
    if not (math.isfinite(envelope) and envelope > 0.0):
        raise ValueError("envelope_m must be a positive number of metres")
    limits = limits or RuntimeLimits.of(geometry, motors, caps)
    law = torque_law(geometry, method, k, q0, np.where(np.isfinite(k_theta), k_theta, 0.0))
    profile = force_profile(geometry, q0, k, d, law, s_m=path_s_m)
    gains_only = achieved_stiffness(geometry, q0, k_theta) if finite else np.full((2, 2), np.nan)
    k_ideal = k.copy() if method is Method.HYBRID else gains_only
    q1 = q0 + joint.delta_q_rad
    q_checked = np.vstack((q0, q1, profile.q_rad))
    tau_checked = law(q_checked)
    force_checked = holding_force_n(geometry, q_checked, tau_checked)
    violations = check_feasibility(
        geometry,
        FeasibilityInputs(
            k_theta_nm_per_rad=k_theta,
            kd_nms_per_rad=kd,
            joint_motion_share=None if method is Method.HYBRID else joint.joint_motion_share,
            k_target_n_per_m=k,
            q_checked_rad=q_checked,
            tau_checked_nm=tau_checked,
            force_checked_n=force_checked,
        ),
        motors=motors,
        caps=caps,
    )
    accuracy: CommandPathAccuracy | None = None
    env: EnvelopeCheck | None = None
    k_ach = np.full((2, 2), np.nan)
    worst = math.inf
    if finite:
        amplitudes = tuple(sorted({*REPORTED_AMPLITUDES_M, envelope}))
        accuracy = command_path_accuracy(geometry, grid, method, k, q0, k_theta, kd, amplitudes)
        rendered = [a for a in accuracy.amplitudes if math.isfinite(a.worst_error)]
        if len(rendered) == len(accuracy.amplitudes):
            w = accuracy.worst
            k_ach, worst = w.k_achieved_n_per_m, w.worst_error
        elif rendered:  # some amplitude leaves the workspace: the error there is unbounded
            k_ach = max(rendered, key=lambda a: a.worst_error).k_achieved_n_per_m
        env = check_envelope(
            geometry,
            grid,
            limits,
            method,
            k,
            q0,
            k_theta,
            kd,
            envelope,
            shape=envelope_shape or EnvelopeShape.default_for(method),
            d_m=d,
            min_singularity_margin_rad=caps.min_singularity_margin_rad,
            push_speed_m_per_s=push_speed_m_per_s,
        )
        violations = _merge(
            violations,
            envelope_violations(env, limits, grid, min_margin_rad=caps.min_singularity_margin_rad),
        )
    ellipse_ok = bool(np.all(np.isfinite(k_ach)))
    return MappingResult(
        method=method,
        q0_rad=q0,
        p0_m=forward_kinematics(geometry, q0),
        d_m=d,
        k_target_n_per_m=k,
        joint=joint,
        kd_nms_per_rad=kd,
        k_achieved_n_per_m=k_ach,
        k_gains_only_n_per_m=gains_only,
        requested_ellipse=ellipse_of(k),
        achieved_ellipse=ellipse_of(k_ach) if ellipse_ok else None,
        worst_error=worst,
        reachability_residual=reachability_residual(geometry, q0, k),
        profile=profile,
        violations=violations,
        k_ideal_n_per_m=k_ideal,
        worst_error_ideal=worst_directional_error(k, k_ideal) if finite else math.inf,
        accuracy=accuracy,
        envelope_m=envelope,
        envelope=env,
    )


def _excess(v: Violation) -> float:
    """How far past its bound a violation is (larger: worse)."""
    if v.limit in (LimitKind.SINGULARITY, LimitKind.JOINT_MOTION):
        return v.bound - v.value
    if v.limit is LimitKind.JOINT_LIMIT:
        return abs(v.value - v.bound)
    return v.value - v.bound


def _merge(first: list[Violation], more: list[Violation]) -> list[Violation]:
    """``first`` with ``more`` added; one violation per (limit, joint, bound): the worse."""
    out = list(first)
    for v in more:
        key = (v.limit, v.joint, v.bound)
        same = [i for i, w in enumerate(out) if (w.limit, w.joint, w.bound) == key]
        if not same:
            out.append(v)
        elif _excess(v) > _excess(out[same[0]]):
            out[same[0]] = v
    return out


__all__ = ["MappingResult", "default_path_m", "map_stiffness", "torque_law"]
