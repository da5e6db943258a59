"""The ``compensated`` method: the hybrid law rendered through an identified, compliant
transmission (layer: backend mapper, pure numpy).

The encoders of the AK70-10 sit on the motor side of the gear. Between a motor's output angle
q_m and its link's angle q sit the gear mesh, the joint's structure (and, on the validation
rig, the pin bearing): a series compliance c (rad/N·m) and a backlash dead band of width b.
A motor holding torque τ on its link sits at

    q_m = q + c ⊙ τ (+ b/2 · sign τ, the flank in contact).

The identification (:mod:`backend.validation.identification`) measures c, b and the gear-side
friction on the rig. This method renders the hybrid target τ_target(q) = −J(q)ᵀ K (p(q) − p0)
(:mod:`backend.stiffness.hybrid`) at the **link** angle: every cycle the host solves
q + c ⊙ τ_target(q) = q_m for q (Newton, :func:`link_angle_estimate`) and commands the motor
torque τ_target(q). Its Kp is the diagonal of the motor-side stiffness this law has at q0,

    K_m = (I − K_q0 C)⁻¹ K_q0,   K_q0 = J0ᵀ K J0,  C = diag(c),

and τ_ff carries the rest (``compensated_feedforward_nm``), exactly as ``hybrid`` splits its
law. Quasi-statically the link then feels τ_target: the endpoint feels K in every direction.

Where compensation is impossible the mapping says so per prescription
(:func:`compensation_violations`): a joint stiffness at or above the transmission's own
stiffness 1/c (c·k_θ ≥ 1: no motor gain, however high, makes the series stiffer than its
stiffest part), a motor-side gain above the motor's Kp limit, or a peak motor torque above
its limit.

What is not compensated, and why: backlash (to keep a link loaded through the dead band the
motor would have to jump the band when the torque changes sign — a negative motor-side
stiffness, unstable under a PD loop; left as is it costs a dead band of b/2 of joint motion
about q0, about 0.5 % of a ±30 mm slope). Friction is fed forward only while the motor
turns (:func:`friction_feedforward_nm`, from the reply's velocity): it offsets the loading and
unloading branches in opposite directions, and Table I's fit, whose turning stops are loading
only and whose stops at 0 unloading only, reads that offset as stiffness (+5 % at 500 N/m).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from backend.stiffness.hybrid import damping_from_stiffness, target_torque_nm
from backend.stiffness.limits import AK70_10, ClinicCaps, LimitKind, MotorLimits, Violation
from backend.stiffness.mapper import MappingResult, map_stiffness
from backend.stiffness.methods import Method
from hardware.arm import ArmGeometry, forward_kinematics, jacobian, second_derivatives

__all__ = [
    "COMPENSATED",
    "CompensatedLaw",
    "CompensatedMapping",
    "CompensatedMethod",
    "JointTransmission",
    "Transmission",
    "compensated_feedforward_nm",
    "compensated_torque_nm",
    "compensation_violations",
    "friction_feedforward_nm",
    "link_angle_estimate",
    "map_compensated",
    "motor_side_stiffness",
]

FloatArray = NDArray[np.float64]
Pair = tuple[float, float]


class CompensatedMethod(enum.StrEnum):
    """The method's name, beside :class:`backend.stiffness.Method` (which holds the methods that
    need nothing but the arm's geometry; this one also needs the identified transmission)."""

    COMPENSATED = "compensated"


COMPENSATED = CompensatedMethod.COMPENSATED

#: Newton iterations of the link-angle estimate (exact Newton, quadratic convergence; the
#: law's cost per cycle is dominated by these).
_NEWTON_ITERATIONS = 5


@dataclass(frozen=True, slots=True)
class JointTransmission:
    """One joint's identified transmission (motor encoder to link, SI).

    Attributes:
        compliance_rad_per_nm: series compliance c between the motor's output angle and the
            link (gear mesh, structure; on the rig also the pin bearing), rad/(N·m); 0 = rigid.
        backlash_rad: total width of the dead band, rad.
        coulomb_nm: gear-side Coulomb friction, N·m.
        viscous_nm_s_per_rad: gear-side viscous friction, N·m·s/rad.
    """

    compliance_rad_per_nm: float
    backlash_rad: float = 0.0
    coulomb_nm: float = 0.0
    viscous_nm_s_per_rad: float = 0.0

    def __post_init__(self) -> None:
        for name in (
            "compliance_rad_per_nm",
            "backlash_rad",
            "coulomb_nm",
            "viscous_nm_s_per_rad",
        ):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"{name} must be a non-negative number, got {value}")

    @property
    def stiffness_nm_per_rad(self) -> float:
        """1/c, N·m/rad (``inf`` when rigid)."""
        c = self.compliance_rad_per_nm
        return 1.0 / c if c > 0.0 else math.inf


@dataclass(frozen=True, slots=True)
class Transmission:
    """Both joints' identified transmissions, (joint 1, joint 2)."""

    joints: tuple[JointTransmission, JointTransmission]

    @property
    def compliance_rad_per_nm(self) -> FloatArray:
        """c per joint, shape (2,), rad/(N·m)."""
        return np.array([j.compliance_rad_per_nm for j in self.joints], dtype=np.float64)

    @classmethod
    def rigid(cls) -> Transmission:
        """No compliance, backlash or friction (``compensated`` then equals ``hybrid``)."""
        return cls((JointTransmission(0.0), JointTransmission(0.0)))


def motor_side_stiffness(kq_nm_per_rad: ArrayLike, c_rad_per_nm: ArrayLike) -> FloatArray:
    """K_m = (I − K_q C)⁻¹ K_q: the joint stiffness the motors must render on their own side so
    that the links feel K_q through the series compliances C = diag(c), N·m/rad, (..., 2, 2).

    Raises:
        ValueError: I − K_q C is singular.
    """
    kq = np.asarray(kq_nm_per_rad, dtype=np.float64)
    c = np.asarray(c_rad_per_nm, dtype=np.float64)
    a = np.eye(2) - kq * c[..., None, :]
    if np.any(np.abs(np.linalg.det(a)) < 1e-12):
        raise ValueError("the joint stiffness equals the transmission's: I - K_q C is singular")
    return np.asarray(np.linalg.solve(a, kq), dtype=np.float64)


def link_angle_estimate(
    geometry: ArmGeometry,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    c_rad_per_nm: ArrayLike,
    q_motor_rad: ArrayLike,
) -> FloatArray:
    """The link angle q at which the law's torque deflects the transmission to the measured
    motor angle: q + c ⊙ τ_target(q) = q_m (Newton from q = q_m), rad, shape (..., 2).

    The Newton matrix is I + C ∂τ_target/∂q with ∂τ_target/∂q = −(JᵀKJ + Σ_k f_k H_k),
    f = K (p(q) − p0) and H_k the second derivatives of p_k (exact: quadratic convergence).
    """
    k = np.asarray(k_n_per_m, dtype=np.float64)
    c = np.asarray(c_rad_per_nm, dtype=np.float64)
    qm = np.asarray(q_motor_rad, dtype=np.float64)
    q = qm.copy()
    if not np.any(c > 0.0):
        return q
    p0 = forward_kinematics(geometry, np.asarray(q0_rad, dtype=np.float64))
    for _ in range(_NEWTON_ITERATIONS):
        tau = target_torque_nm(geometry, k, q0_rad, q)
        r = q + c * tau - qm
        j = jacobian(geometry, q)
        f = (k @ (forward_kinematics(geometry, q) - p0)[..., None])[..., 0]
        h = second_derivatives(geometry, q)
        kq = (
            np.swapaxes(j, -1, -2) @ k @ j
            + f[..., 0, None, None] * h[..., 0, :, :]
            + f[..., 1, None, None] * h[..., 1, :, :]
        )
        a = np.eye(2) - c[..., :, None] * kq
        q = q - np.linalg.solve(a, r[..., None])[..., 0]
    return q


def compensated_torque_nm(
    geometry: ArmGeometry,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    c_rad_per_nm: ArrayLike,
    q_motor_rad: ArrayLike,
) -> FloatArray:
    """The motor torque of the law at a measured motor angle: τ_target(link estimate), N·m."""
    q = link_angle_estimate(geometry, k_n_per_m, q0_rad, c_rad_per_nm, q_motor_rad)
    return target_torque_nm(geometry, k_n_per_m, q0_rad, q)


def compensated_feedforward_nm(
    geometry: ArmGeometry,
    k_n_per_m: ArrayLike,
    q0_rad: ArrayLike,
    kp_nm_per_rad: ArrayLike,
    c_rad_per_nm: ArrayLike,
    q_motor_rad: ArrayLike,
) -> FloatArray:
    """τ_ff(q_m) = τ_target(link estimate) − Kp ⊙ (q0 − q_m), N·m, shape (..., 2): what the
    host adds every cycle to the motor's own Kp about q0 (as ``hybrid`` does)."""
    qm = np.asarray(q_motor_rad, dtype=np.float64)
    tau = compensated_torque_nm(geometry, k_n_per_m, q0_rad, c_rad_per_nm, qm)
    return tau - np.asarray(kp_nm_per_rad, dtype=np.float64) * (np.asarray(q0_rad) - qm)


#: Velocity scale of the friction feed-forward's smoothed sign, rad/s: two steps of the
#: AK70-10's 12-bit velocity reply (100 rad/s / 4095), so that a reading of zero (at rest, or
#: creeping below one step) feeds nothing forward and one step feeds less than half.
FRICTION_SMOOTHING_RAD_PER_S = 0.05


def friction_feedforward_nm(
    transmission: Transmission,
    qd_motor_rad_per_s: ArrayLike,
    *,
    smoothing_rad_per_s: float = FRICTION_SMOOTHING_RAD_PER_S,
) -> FloatArray:
    """The identified gear-side friction, fed forward: τ_c tanh(q̇_m/ω) + b q̇_m, N·m, (..., 2).

    It acts only while the motor turns (the reply's velocity is its only input, no
    integration), so at rest it is exactly zero and cannot hold or push the arm.
    """
    qd = np.asarray(qd_motor_rad_per_s, dtype=np.float64)
    tc = np.array([j.coulomb_nm for j in transmission.joints])
    b = np.array([j.viscous_nm_s_per_rad for j in transmission.joints])
    return np.asarray(tc * np.tanh(qd / smoothing_rad_per_s) + b * qd, dtype=np.float64)


class CompensatedLaw:
    """The per-cycle feed-forward of a compensated prescription, in plain floats.

    ``law(q_motor_rad, qd_motor_rad_per_s)`` returns τ_ff = τ_target(link estimate) −
    Kp ⊙ (q0 − q_m) + the friction feed-forward, N·m per joint: exactly
    :func:`compensated_feedforward_nm` + :func:`friction_feedforward_nm` for one state, written
    out with ``math`` (two joints, once a cycle: numpy's per-call overhead would dominate).

    Args:
        geometry: the arm.
        k_n_per_m: target stiffness, 2x2, N/m.
        q0_rad: reference pose, rad.
        kp_nm_per_rad: the motors' Kp, N·m/rad.
        transmission: the identified transmission.
    """

    def __init__(
        self,
        geometry: ArmGeometry,
        k_n_per_m: ArrayLike,
        q0_rad: ArrayLike,
        kp_nm_per_rad: ArrayLike,
        transmission: Transmission,
    ) -> None:
        k = np.asarray(k_n_per_m, dtype=np.float64)
        q0 = np.asarray(q0_rad, dtype=np.float64)
        kp = np.asarray(kp_nm_per_rad, dtype=np.float64)
        self._l1, self._l2 = geometry.l1_m, geometry.l2_m
        self._kxx, self._kxy, self._kyx, self._kyy = (float(v) for v in k.ravel())
        self._q0 = (float(q0[0]), float(q0[1]))
        self._p0 = self._fk(*self._q0)
        self._kp = (float(kp[0]), float(kp[1]))
        j1, j2 = transmission.joints
        self._c = (j1.compliance_rad_per_nm, j2.compliance_rad_per_nm)
        self._tc = (j1.coulomb_nm, j2.coulomb_nm)
        self._b = (j1.viscous_nm_s_per_rad, j2.viscous_nm_s_per_rad)

    def _fk(self, q1: float, q2: float) -> tuple[float, float]:
        return (
            self._l1 * math.cos(q1) - self._l2 * math.sin(q2),
            self._l1 * math.sin(q1) + self._l2 * math.cos(q2),
        )

    def _target(self, q1: float, q2: float) -> tuple[float, float, float, float, float, float]:
        """τ_target(q) and the four entries of −∂τ_target/∂q (row-major)."""
        l1, l2 = self._l1, self._l2
        s1, c1, s2, c2 = math.sin(q1), math.cos(q1), math.sin(q2), math.cos(q2)
        dx = l1 * c1 - l2 * s2 - self._p0[0]
        dy = l1 * s1 + l2 * c2 - self._p0[1]
        fx = self._kxx * dx + self._kxy * dy
        fy = self._kyx * dx + self._kyy * dy
        # J = [[a, b], [c, d]]
        a, b, c, d = -l1 * s1, -l2 * c2, l1 * c1, -l2 * s2
        tau1 = -(a * fx + c * fy)
        tau2 = -(b * fx + d * fy)
        # J^T K J + sum_k f_k H_k (H: d2x/dq1² = -l1 c1, d2y/dq1² = -l1 s1, d2x/dq2² = l2 s2,
        # d2y/dq2² = -l2 c2; no mixed terms)
        ka = self._kxx * a + self._kxy * c
        kb = self._kxx * b + self._kxy * d
        kc = self._kyx * a + self._kyy * c
        kd = self._kyx * b + self._kyy * d
        m11 = a * ka + c * kc + fx * (-l1 * c1) + fy * (-l1 * s1)
        m12 = a * kb + c * kd
        m21 = b * ka + d * kc
        m22 = b * kb + d * kd + fx * (l2 * s2) + fy * (-l2 * c2)
        return tau1, tau2, m11, m12, m21, m22

    def __call__(self, q_motor_rad: Pair, qd_motor_rad_per_s: Pair) -> Pair:
        """τ_ff for one reading, N·m per joint."""
        qm1, qm2 = q_motor_rad
        c1, c2 = self._c
        q1, q2 = qm1, qm2
        tau1, tau2, *_ = self._target(q1, q2)
        if c1 > 0.0 or c2 > 0.0:
            for _ in range(_NEWTON_ITERATIONS):
                tau1, tau2, m11, m12, m21, m22 = self._target(q1, q2)
                r1 = q1 + c1 * tau1 - qm1
                r2 = q2 + c2 * tau2 - qm2
                a11, a12 = 1.0 - c1 * m11, -c1 * m12
                a21, a22 = -c2 * m21, 1.0 - c2 * m22
                det = a11 * a22 - a12 * a21
                q1 -= (a22 * r1 - a12 * r2) / det
                q2 -= (a11 * r2 - a21 * r1) / det
            tau1, tau2, *_ = self._target(q1, q2)
        w = FRICTION_SMOOTHING_RAD_PER_S
        v1, v2 = qd_motor_rad_per_s
        return (
            tau1
            - self._kp[0] * (self._q0[0] - qm1)
            + self._tc[0] * math.tanh(v1 / w)
            + self._b[0] * v1,
            tau2
            - self._kp[1] * (self._q0[1] - qm2)
            + self._tc[1] * math.tanh(v2 / w)
            + self._b[1] * v2,
        )


@dataclass(frozen=True, slots=True)
class CompensatedMapping:
    """A ``compensated`` prescription.

    Attributes:
        rigid: the ``hybrid`` mapping of the same target (what a rigid arm would need, with
            its kinematic checks, force profile and the link-side torques).
        transmission: the identified transmission used.
        kp_nm_per_rad: motor-side Kp to command, diag(K_m) (NaN where infeasible), (2,).
        kd_nms_per_rad: Kd to command, (2,).
        motor_stiffness_nm_per_rad: K_m, (2, 2) (NaN where c·k ≥ 1).
        violations: every violated limit: the rigid mapping's and the compensation's.
    """

    rigid: MappingResult
    transmission: Transmission
    kp_nm_per_rad: FloatArray
    kd_nms_per_rad: FloatArray
    motor_stiffness_nm_per_rad: FloatArray
    violations: list[Violation]

    @property
    def feasible(self) -> bool:
        """True when no limit is violated."""
        return not self.violations

    @property
    def c_rad_per_nm(self) -> FloatArray:
        """The transmission compliances, (2,)."""
        return self.transmission.compliance_rad_per_nm


def compensation_violations(
    kq_nm_per_rad: FloatArray,
    transmission: Transmission,
    kp_nm_per_rad: FloatArray,
    *,
    motors: tuple[MotorLimits, MotorLimits],
    caps: ClinicCaps,
) -> list[Violation]:
    """Why a compensated prescription cannot be rendered (empty when it can).

    Args:
        kq_nm_per_rad: the link-side joint stiffness at q0, J0ᵀ K J0, (2, 2).
        transmission: the identified transmission.
        kp_nm_per_rad: the motor-side gains diag(K_m), (2,) (NaN where there are none).
    """
    out: list[Violation] = []
    c = transmission.compliance_rad_per_nm
    for i, motor in enumerate(motors):
        joint, k_link = i + 1, float(kq_nm_per_rad[i, i])
        k_t = transmission.joints[i].stiffness_nm_per_rad
        kp = float(kp_nm_per_rad[i])
        kp_max = motor.kp_max_nm_per_rad
        if caps.kp_max_nm_per_rad is not None:
            kp_max = min(kp_max, caps.kp_max_nm_per_rad)
        if c[i] * k_link >= 1.0 or not math.isfinite(kp) or kp <= 0.0:
            out.append(
                Violation(
                    LimitKind.JOINT_STIFFNESS_MAX,
                    k_link,
                    k_t,
                    "N·m/rad",
                    f"joint {joint} would need {k_link:.1f} N·m/rad at the link, at or above "
                    f"the stiffness of its own transmission ({k_t:.1f} N·m/rad): no motor "
                    "gain can compensate that; lower the stiffness",
                    joint,
                )
            )
        elif kp > kp_max:
            out.append(
                Violation(
                    LimitKind.JOINT_STIFFNESS_MAX,
                    kp,
                    kp_max,
                    "N·m/rad",
                    f"joint {joint} motor would need Kp {kp:.1f} N·m/rad to render "
                    f"{k_link:.1f} N·m/rad through its transmission ({k_t:.1f} N·m/rad), "
                    f"above the limit {kp_max:.1f} N·m/rad by {kp - kp_max:.1f} N·m/rad",
                    joint,
                )
            )
    return out


def map_compensated(
    geometry: ArmGeometry,
    q0_rad: ArrayLike,
    k_n_per_m: ArrayLike,
    d_m: ArrayLike,
    transmission: Transmission,
    *,
    motors: tuple[MotorLimits, MotorLimits] = (AK70_10, AK70_10),
    caps: ClinicCaps | None = None,
    path_s_m: FloatArray | None = None,
) -> CompensatedMapping:
    """Map one prescription with the ``compensated`` method.

    The rigid ``hybrid`` mapping supplies the kinematic and torque checks (the link-side
    torque is the motor's, quasi-statically); on top come the compensation's own limits.
    Arguments as :func:`backend.stiffness.map_stiffness`.

    Raises:
        As :func:`backend.stiffness.map_stiffness`.
    """
    caps = caps or ClinicCaps()
    rigid = map_stiffness(
        geometry,
        q0_rad,
        k_n_per_m,
        d_m,
        Method.HYBRID,
        motors=motors,
        caps=caps,
        path_s_m=path_s_m,
    )
    q0 = rigid.q0_rad
    j0 = jacobian(geometry, q0)
    kq0 = j0.T @ rigid.k_target_n_per_m @ j0
    c = transmission.compliance_rad_per_nm
    if np.all(c * np.diag(kq0) < 1.0):
        km = motor_side_stiffness(kq0, c)
        kp = np.diag(km).copy()
    else:
        km = np.full((2, 2), np.nan)
        kp = np.full(2, np.nan)
    kd = damping_from_stiffness(np.where(np.isfinite(kp), kp, 0.0))
    extra = compensation_violations(kq0, transmission, kp, motors=motors, caps=caps)
    # the rigid mapping's Kp/Kd checks are about gains this method does not command
    kept = [
        v
        for v in rigid.violations
        if v.limit not in (LimitKind.JOINT_STIFFNESS_MAX, LimitKind.DAMPING_MAX)
    ]
    for i, motor in enumerate(motors):
        if not 0.0 <= float(kd[i]) <= motor.kd_max_nms_per_rad:
            kept.append(
                Violation(
                    LimitKind.DAMPING_MAX,
                    float(kd[i]),
                    motor.kd_max_nms_per_rad,
                    "N·m·s/rad",
                    f"joint {i + 1} damping {float(kd[i]):.3f} N·m·s/rad is outside 0 ... "
                    f"{motor.kd_max_nms_per_rad:.3f} N·m·s/rad",
                    i + 1,
                )
            )
    return CompensatedMapping(
        rigid=rigid,
        transmission=transmission,
        kp_nm_per_rad=kp,
        kd_nms_per_rad=kd,
        motor_stiffness_nm_per_rad=km,
        violations=extra + kept,
    )
