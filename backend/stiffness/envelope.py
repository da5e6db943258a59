"""Feasibility over a prescription's envelope (layer: backend mapper, pure numpy).

A prescription must render every displacement up to its envelope radius (default: the length of
the predicted displacement; 30 mm in the paper's protocol), in every direction
(:attr:`EnvelopeShape.ALL_DIRECTIONS`, the default for ``hybrid``, which renders K in all
directions) or along the predicted displacement's line, both ways
(:attr:`EnvelopeShape.PREDICTED_LINE`, the default for ``paper``/``secant``, whose gains are
made for that direction and are not a spring in the others). At points on rings of the
envelope (``n_radii`` rings, ``n_directions`` directions each) the endpoint is held
still (a push), and there the control process's law gives a command (through the 16-bit
position reply, :func:`backend.stiffness.command_path.host_command`) and the firmware a torque.
Each point is checked with the control process's own per-cycle checks
(:mod:`backend.stiffness.runtime_limits`):

- the command: Kp and Kd ranges; the torque the supervisor computes from the command at the
  measured state, Kp (q0 - q^) + Kd (qd_des - qd) + t_ff, with qd the joint speed of a push at
  ``push_speed_m_per_s`` in the worst direction; and |t_ff| alone;
- the state: the joints inside their virtual walls; the measured torque (the firmware's torque
  as the 12-bit reply reports it); the interaction force;
- the arm: every point reachable, and away from the singular set by the clinic's margin.

Vectorised over poses (leading shape ``...`` of q0): the workspace maps use the same function.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.stiffness.command_path import directions, holding_force_2x2_n, host_command
from backend.stiffness.limits import LimitKind, Violation
from backend.stiffness.methods import Method
from backend.stiffness.runtime_limits import (
    RuntimeLimits,
    command_limit_checks,
    force_ok,
    state_limit_checks,
)
from backend.stiffness.wire import CommandGrid
from hardware.arm import (
    ArmGeometry,
    elbow_branch,
    forward_kinematics,
    inverse_kinematics_masked,
    jacobian,
    singularity_margin_rad,
)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


class EnvelopeShape(enum.StrEnum):
    """Which directions the envelope covers (module docstring)."""

    ALL_DIRECTIONS = "all_directions"
    PREDICTED_LINE = "predicted_line"

    @classmethod
    def default_for(cls, method: Method) -> EnvelopeShape:
        """ALL_DIRECTIONS for ``hybrid``, PREDICTED_LINE for ``paper`` and ``secant``."""
        return cls.ALL_DIRECTIONS if method is Method.HYBRID else cls.PREDICTED_LINE


#: A push's endpoint speed the torque check allows for (damping torque Kd qd), m/s. Default
#: quasi-static, as the validation protocol and a held push; a faster push adds Kd qd.
DEFAULT_PUSH_SPEED_M_PER_S = 0.0


@dataclass(frozen=True, slots=True)
class EnvelopeCheck:
    """The worst of every checked quantity over the envelope (leading shape ``...``).

    Attributes:
        envelope_m: the envelope radius, m.
        shape: the directions it covers.
        reachable: every point lies in the workspace, (...,).
        q_lowest_rad / q_highest_rad: joint angle extremes over the envelope, (..., 2).
        singularity_margin_rad: the smallest distance from the singular set, (...,).
        tau_command_nm: largest |torque| the supervisor computes from a command, (..., 2).
        tau_ff_nm: largest |t_ff| sent, (..., 2).
        tau_measured_nm: largest |torque| the motors report, (..., 2).
        force_n: largest interaction force magnitude, (...,).
        ok: no run-time limit trips anywhere in the envelope, (...,) (gains, torques, walls,
            force; reachability and the singularity margin included).
    """

    envelope_m: float
    shape: EnvelopeShape
    reachable: BoolArray
    q_lowest_rad: FloatArray
    q_highest_rad: FloatArray
    singularity_margin_rad: FloatArray
    tau_command_nm: FloatArray
    tau_ff_nm: FloatArray
    tau_measured_nm: FloatArray
    force_n: FloatArray
    ok: BoolArray


def check_envelope(
    geometry: ArmGeometry,
    grid: CommandGrid,
    limits: RuntimeLimits,
    method: Method,
    k_n_per_m: FloatArray,
    q0_rad: FloatArray,
    kp_nm_per_rad: FloatArray,
    kd_nms_per_rad: FloatArray,
    envelope_m: float,
    *,
    shape: EnvelopeShape = EnvelopeShape.ALL_DIRECTIONS,
    d_m: FloatArray | None = None,
    min_singularity_margin_rad: float,
    push_speed_m_per_s: float = DEFAULT_PUSH_SPEED_M_PER_S,
    n_directions: int = 36,
    n_radii: int = 5,
) -> EnvelopeCheck:
    """Check every point of the envelope (module docstring). Gains (..., 2) per pose; ``d_m``
    (2,) gives the line of :attr:`EnvelopeShape.PREDICTED_LINE`."""
    if not (math.isfinite(envelope_m) and envelope_m > 0):
        raise ValueError("the envelope must be a positive number of metres")
    if not (math.isfinite(push_speed_m_per_s) and push_speed_m_per_s >= 0):
        raise ValueError("the push speed must be a non-negative number of m/s")
    q0 = np.asarray(q0_rad, dtype=np.float64)
    kp = np.asarray(kp_nm_per_rad, dtype=np.float64)[..., None, :]
    kd = np.asarray(kd_nms_per_rad, dtype=np.float64)[..., None, :]
    if shape is EnvelopeShape.ALL_DIRECTIONS:
        u = directions(n_directions)
    else:
        if d_m is None or not float(np.hypot(d_m[0], d_m[1])) > 0:
            raise ValueError("the predicted line needs a non-zero predicted displacement")
        w = np.asarray(d_m, dtype=np.float64) / float(np.hypot(d_m[0], d_m[1]))
        u = np.stack((w, -w))
        n_radii = max(n_radii, 15)  # the line: as fine as the paper's 2 mm stops
    radii = envelope_m * np.arange(1, n_radii + 1) / n_radii
    offsets = (radii[:, None, None] * u[None, :, :]).reshape(-1, 2)  # (N, 2)
    p = forward_kinematics(geometry, q0)[..., None, :] + offsets
    q, reachable_pts = inverse_kinematics_masked(
        geometry, p, branch=elbow_branch(q0)[..., None], q_near_rad=q0[..., None, :]
    )
    q0b = q0[..., None, :]
    qd_des, tau_ff = host_command(geometry, grid, method, k_n_per_m, q0b, kp, kd, q)
    tau_fw = grid.firmware_torque_nm(
        q,
        q_des_rad=q0b,
        kp_nm_per_rad=kp,
        kd_nms_per_rad=kd,
        tau_ff_nm=tau_ff,
        qd_des_rad_per_s=qd_des,
    )
    # The supervisor's torque of the command at the measured state, plus the damping of a push.
    j = jacobian(geometry, q)
    with np.errstate(divide="ignore", invalid="ignore"):
        det = j[..., 0, 0] * j[..., 1, 1] - j[..., 0, 1] * j[..., 1, 0]
        # |row i of J^-1| : J^-1 = [[d, -b], [-c, a]] / det
        row1 = np.hypot(j[..., 1, 1], j[..., 0, 1]) / np.abs(det)
        row2 = np.hypot(j[..., 1, 0], j[..., 0, 0]) / np.abs(det)
    qd_push = push_speed_m_per_s * np.stack((row1, row2), axis=-1)
    q_meas = grid.reply_q_rad(q)
    tau_static = kp * (q0b - q_meas) + kd * qd_des + tau_ff
    tau_cmd = np.abs(tau_static) + kd * qd_push
    tau_meas = np.abs(grid.reply_tau_nm(tau_fw))
    force = np.linalg.norm(holding_force_2x2_n(geometry, q, tau_fw), axis=-1)
    margin = singularity_margin_rad(np.nan_to_num(q, nan=0.5 * math.pi))
    margin = np.where(reachable_pts, margin, 0.0)

    lim = limits
    ok_pts = np.ones(q.shape[:-1], dtype=bool)
    for i in (0, 1):
        c = command_limit_checks(
            kp[..., i],
            kd[..., i],
            tau_ff[..., i],
            tau_cmd[..., i],
            tau_max_nm=lim.tau_max_nm[i],
            kp_max_nm_per_rad=lim.kp_max_nm_per_rad[i],
            kd_max_nms_per_rad=lim.kd_max_nms_per_rad[i],
        )
        st = state_limit_checks(
            q[..., i],
            tau_meas[..., i],
            q_min_rad=lim.q_min_rad[i],
            q_max_rad=lim.q_max_rad[i],
            tau_max_nm=lim.tau_max_nm[i],
        )
        ok_pts &= c.kp_ok & c.kd_ok & c.torque_ok & st.wall_ok & st.torque_ok
        # the field itself: a clamp by the codec is a fault too
        ok_pts &= np.abs(tau_ff[..., i]) < grid.model.t_nm.max_value - grid.t_quantum_nm
    ok_pts &= force_ok(force, force_max_n=lim.force_max_n) & np.isfinite(force)
    ok_pts &= reachable_pts & (margin >= min_singularity_margin_rad)

    def peak(x: FloatArray) -> FloatArray:
        return np.max(np.where(reachable_pts[..., None], x, 0.0), axis=-2)

    return EnvelopeCheck(
        envelope_m=envelope_m,
        shape=shape,
        reachable=np.all(reachable_pts, axis=-1),
        q_lowest_rad=np.min(np.where(reachable_pts[..., None], q, np.inf), axis=-2),
        q_highest_rad=np.max(np.where(reachable_pts[..., None], q, -np.inf), axis=-2),
        singularity_margin_rad=np.min(margin, axis=-1),
        tau_command_nm=peak(tau_cmd),
        tau_ff_nm=peak(np.abs(tau_ff)),
        tau_measured_nm=peak(tau_meas),
        force_n=np.max(np.where(reachable_pts, force, 0.0), axis=-1),
        ok=np.all(ok_pts, axis=-1),
    )


def envelope_violations(
    check: EnvelopeCheck, limits: RuntimeLimits, grid: CommandGrid, *, min_margin_rad: float
) -> list[Violation]:
    """The violated limits of a single-pose :class:`EnvelopeCheck`, with value and bound."""
    out: list[Violation] = []
    mm = check.envelope_m * 1e3
    line = check.shape is EnvelopeShape.PREDICTED_LINE
    where = f"for a push of up to {mm:.0f} mm " + (
        "along the predicted displacement" if line else "in some direction"
    )
    if not bool(check.reachable):
        out.append(
            Violation(
                LimitKind.WORKSPACE,
                check.envelope_m,
                check.envelope_m,
                "m",
                f"a push {where[4:]} leaves the arm's reach; choose "
                "a reference pose further from the edge of the workspace or a smaller envelope",
            )
        )
    for i in (0, 1):
        joint = i + 1
        tau_max = limits.tau_max_nm[i]
        tau = max(float(check.tau_command_nm[i]), float(check.tau_measured_nm[i]))
        if tau > tau_max:
            out.append(
                Violation(
                    LimitKind.TORQUE,
                    tau,
                    tau_max,
                    "N·m",
                    f"joint {joint} would need {tau:.2f} N·m {where}, above the limit "
                    f"{tau_max:.2f} N·m by {tau - tau_max:.2f} N·m",
                    joint,
                )
            )
        ff = float(check.tau_ff_nm[i])
        ff_max = min(tau_max, grid.model.t_nm.max_value - grid.t_quantum_nm)
        if ff > ff_max:
            out.append(
                Violation(
                    LimitKind.FEEDFORWARD_TORQUE,
                    ff,
                    ff_max,
                    "N·m",
                    f"joint {joint}'s feed-forward would reach {ff:.2f} N·m {where}, above the "
                    f"limit {ff_max:.2f} N·m by {ff - ff_max:.2f} N·m",
                    joint,
                )
            )
        lo, hi = float(check.q_lowest_rad[i]), float(check.q_highest_rad[i])
        for value, bound, side in (
            (lo, limits.q_min_rad[i], "below"),
            (hi, limits.q_max_rad[i], "above"),
        ):
            beyond = value < bound if side == "below" else value > bound
            if beyond and math.isfinite(value):
                out.append(
                    Violation(
                        LimitKind.JOINT_LIMIT,
                        value,
                        bound,
                        "rad",
                        f"joint {joint} reaches {math.degrees(value):.2f} deg {where}, {side} "
                        f"its limit {math.degrees(bound):.2f} deg by "
                        f"{abs(math.degrees(value - bound)):.2f} deg",
                        joint,
                    )
                )
    margin = float(check.singularity_margin_rad)
    if bool(check.reachable) and margin < min_margin_rad:
        out.append(
            Violation(
                LimitKind.SINGULARITY,
                margin,
                min_margin_rad,
                "rad",
                f"the arm comes within {math.degrees(margin):.2f} deg of the singularity (links "
                f"aligned or folded) {where}; the minimum is "
                f"{math.degrees(min_margin_rad):.2f} deg",
            )
        )
    force = float(check.force_n)
    if force > limits.force_max_n:
        out.append(
            Violation(
                LimitKind.FORCE,
                force,
                limits.force_max_n,
                "N",
                f"the endpoint force reaches {force:.1f} N {where}, above the cap "
                f"{limits.force_max_n:.1f} N",
            )
        )
    return out
