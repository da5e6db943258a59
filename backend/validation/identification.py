"""Identification of each joint's transmission on the validation rig (layer: backend
validation, experiment).

What it measures: per joint, the series compliance between the motor's encoder and the link,
the backlash, and the gear-side friction (:class:`backend.stiffness.compensated.Transmission`),
from what the rig measures and nothing else: the carriage position, the F/T sensor and the
motors' replies (angle, velocity) with the commands it sent. The same :class:`Rig` as the
validation runner (the real driver, carriage and sensor on the hardware rig; their simulated
twins in simulated time).

Protocol (:class:`IdentificationProtocol`), at each pose and along each axis:

1. mount at the pose, zero gains, tare the sensor; ramp the motors into a known Kp about the
   pose (no feed-forward);
2. sweep the carriage slowly 0 → +A → −A → 0 (``slow_speed``), then once more fast
   (``fast_speed``), sampling every control cycle.

Per sample: the link angle is q = IK(p0 + s u) (the pin holds the endpoint on the carriage);
the torque the transmission puts on the link is τ = −J(q)ᵀ f (f: the force the rig applies on
the arm; quasi-static); the deflection is δ = q_m − q (q_m: the encoder). Then per joint:

- compliance and backlash: δ = c τ + (b/2) sign τ + o_sweep, least squares over the samples
  with |τ| above ``torque_threshold`` (outside the dead band, in contact on one flank or the
  other: the loading/unloading loop of δ against τ is two parallel lines b apart); o_sweep is
  each sweep's offset (encoder against link, where the mount left the gear in its dead band);
- friction: the motor's commanded torque minus the transmission's, τ_m − τ = τ_c sign q̇_m +
  b q̇_m, over the samples where the motor turns (|q̇_m| ≥ ``min_speed``).

What is lumped: the rig's pin bearing is in series with the transmission, so c includes it
(at the paper's poses, where the links are perpendicular, a Cartesian compliance c_pin is a
joint compliance c_pin/l_i² on each joint exactly). That is what the validation measures
against the carriage; for the patient the pin's share (≈ 3 % of c) is over-compensation.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.control.controllers import Prescription
from backend.stiffness import Axis, Method
from backend.stiffness.compensated import JointTransmission, Transmission
from backend.validation.protocol import TestSpec, ValidationProtocol
from backend.validation.rig import Rig
from backend.validation.runner import _TARE_S, _AbortError, _Loop, _safe
from hardware.arm import elbow_branch, forward_kinematics, inverse_kinematics, jacobian

__all__ = [
    "IdentificationError",
    "IdentificationProtocol",
    "IdentificationResult",
    "JointFit",
    "fit_transmission",
    "identify_transmission",
]

FloatArray = NDArray[np.float64]
Pair = tuple[float, float]

#: Sample columns: sweep index, carriage s (m), q_m1, q_m2 (rad), qd_m1, qd_m2 (rad/s),
#: τ_cmd1, τ_cmd2 (N·m), f_x, f_y (N, rig on arm).
_COLUMNS = 10


class IdentificationError(RuntimeError):
    """The identification could not run or its data cannot determine a parameter."""


@dataclass(frozen=True, slots=True)
class IdentificationProtocol:
    """The identification's protocol (SI).

    Attributes:
        poses_rad: poses (θ1, θ2) at which to sweep, rad.
        axes: sweep directions.
        kp_nm_per_rad: the known motor gains during the sweeps (Kd is zero), N·m/rad.
        amplitude_m: the carriage sweeps ±amplitude, m.
        slow_speed_m_per_s / fast_speed_m_per_s: carriage speeds of the two sweeps, m/s.
        control_period_s: the control period, s.
        ramp_s: gain ramp, s.
        torque_threshold_nm: samples with |τ| below this are in or near the dead band, N·m.
        min_speed_rad_per_s: friction samples need the motor at least this fast, rad/s (two
            steps of the AK70-10's 12-bit velocity reply).
        force_limit_n: abort above this interaction force, N.
    """

    poses_rad: tuple[Pair, ...] = ((0.0, 0.0), (math.radians(30.0), math.radians(30.0)))
    axes: tuple[Axis, ...] = (Axis.X, Axis.Y)
    kp_nm_per_rad: Pair = (150.0, 150.0)
    amplitude_m: float = 0.015
    slow_speed_m_per_s: float = 0.020
    fast_speed_m_per_s: float = 0.060
    control_period_s: float = 0.002
    ramp_s: float = 0.3
    torque_threshold_nm: float = 1.0
    min_speed_rad_per_s: float = 0.05
    force_limit_n: float = 150.0

    def __post_init__(self) -> None:
        positive = (
            "amplitude_m",
            "slow_speed_m_per_s",
            "fast_speed_m_per_s",
            "control_period_s",
            "ramp_s",
            "torque_threshold_nm",
            "min_speed_rad_per_s",
            "force_limit_n",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be positive, got {value}")
        if not all(math.isfinite(k) and k > 0 for k in self.kp_nm_per_rad):
            raise ValueError("kp_nm_per_rad must be positive")
        if not self.poses_rad or not self.axes:
            raise ValueError("the identification needs at least one pose and one axis")

    def to_json(self) -> dict[str, object]:
        """Plain JSON data."""
        data = dataclasses.asdict(self)
        data["poses_rad"] = [list(q) for q in self.poses_rad]
        data["axes"] = [a.value for a in self.axes]
        data["kp_nm_per_rad"] = list(self.kp_nm_per_rad)
        return data


@dataclass(frozen=True, slots=True)
class JointFit:
    """One joint's fit and how well the data determined it.

    Attributes:
        transmission: the identified parameters.
        compliance_stderr_rad_per_nm: standard error of c from the fit's residuals.
        deflection_rms_rad: RMS residual of the deflection fit, rad.
        friction_rms_nm: RMS residual of the friction fit, N·m.
        n_deflection / n_friction: samples used by each fit.
        torque_range_nm: the largest |τ| the sweeps put on the joint, N·m.
    """

    transmission: JointTransmission
    compliance_stderr_rad_per_nm: float
    deflection_rms_rad: float
    friction_rms_nm: float
    n_deflection: int
    n_friction: int
    torque_range_nm: float

    def to_json(self) -> dict[str, float | int]:
        """Plain JSON data."""
        t = self.transmission
        return {
            "compliance_rad_per_nm": t.compliance_rad_per_nm,
            "stiffness_nm_per_rad": t.stiffness_nm_per_rad,
            "backlash_rad": t.backlash_rad,
            "coulomb_nm": t.coulomb_nm,
            "viscous_nm_s_per_rad": t.viscous_nm_s_per_rad,
            "compliance_stderr_rad_per_nm": self.compliance_stderr_rad_per_nm,
            "deflection_rms_rad": self.deflection_rms_rad,
            "friction_rms_nm": self.friction_rms_nm,
            "n_deflection": self.n_deflection,
            "n_friction": self.n_friction,
            "torque_range_nm": self.torque_range_nm,
        }


@dataclass(frozen=True, slots=True)
class IdentificationResult:
    """The identified transmission and the evidence.

    Attributes:
        joints: per joint fit, (joint 1, joint 2).
        protocol: what was run.
        samples: every sample, shape (n, 10) (see ``_COLUMNS``).
        rig_time_s: the rig's time the identification took, s.
    """

    joints: tuple[JointFit, JointFit]
    protocol: IdentificationProtocol
    samples: FloatArray
    rig_time_s: float

    @property
    def transmission(self) -> Transmission:
        """The identified transmission (for ``compensated.map_compensated``)."""
        return Transmission((self.joints[0].transmission, self.joints[1].transmission))


def _sweep(
    rig: Rig,
    protocol: IdentificationProtocol,
    q0: Pair,
    axis: Axis,
    index: int,
    rows: list[list[float]],
    cancel: Callable[[], bool],
) -> None:
    """Mount, ramp into the known gains, sweep slow then fast; append the samples."""
    spec = TestSpec(index + 1, q0, axis, 1.0, 1.0)
    vp = ValidationProtocol(
        control_period_s=protocol.control_period_s,
        ramp_s=protocol.ramp_s,
        force_limit_n=protocol.force_limit_n,
    )
    loop = _Loop(rig, vp, spec, cancel)
    u = spec.direction
    kp = protocol.kp_nm_per_rad
    # no Kd: the firmware's damping acts on its own velocity estimate, not the reply's, and
    # would show as viscous friction (the transmission's damper and the pin keep it stable)
    kd = (0.0, 0.0)
    try:
        rig.prepare(q0, u)
        reading = rig.arm.enable()
        if reading.faults:
            raise _AbortError("enable failed: " + "; ".join(f.message for f in reading.faults))
        loop.reading = reading
        tare = []
        for _ in range(max(1, round(_TARE_S / loop.period_s))):
            loop.cycle()
            tare.append(rig.sensor.planar_force_on_sensor_base_n())
        loop.bias_n = (float(np.mean([t[0] for t in tare])), float(np.mean([t[1] for t in tare])))
        loop.modes.set_prescription(
            Prescription(
                q0_rad=q0,
                k_n_per_m=((1.0, 0.0), (0.0, 1.0)),  # not used by the Kp mode
                method=Method.PAPER,  # plain Kp about q0
                kp_nm_per_rad=kp,
                kd_nms_per_rad=kd,
                d_m=(0.0, 0.0),
            ),
            rig.now_s(),
        )
        loop.run_for(protocol.ramp_s + 0.05)
        a = protocol.amplitude_m
        for speed in (protocol.slow_speed_m_per_s, protocol.fast_speed_m_per_s):
            rig.actuator.set_speed(speed)
            for target in (a, -a, 0.0):
                rig.actuator.move_to(target)
                deadline = rig.now_s() + 3.0 * abs(target - rig.actuator.position_m) / speed + 1.0
                loop._next_poll_s = -math.inf
                while loop.carriage_moving():
                    r = loop.cycle()
                    f = loop.rig_force_n()
                    loop.check_force(f)
                    if rig.now_s() > deadline:
                        raise _AbortError(f"the carriage did not reach {target * 1e3:.1f} mm")
                    # the motor's torque now: the command in force, at the replied state
                    tau = loop.last_command.torque_nm(r.q_rad, r.qd_rad_per_s)
                    rows.append(
                        [
                            float(index),
                            rig.actuator.position_m,
                            *r.q_rad,
                            *r.qd_rad_per_s,
                            *tau,
                            *f,
                        ]
                    )
    except _AbortError as exc:
        raise IdentificationError(f"sweep at {spec.pose_label} along {axis.value}: {exc}") from exc
    finally:
        _safe(rig)


def identify_transmission(
    rig: Rig,
    protocol: IdentificationProtocol | None = None,
    *,
    cancel: Callable[[], bool] | None = None,
) -> IdentificationResult:
    """Run the identification on ``rig`` and fit the transmission (see the module docstring).

    Raises:
        IdentificationError: a sweep faulted, or the data cannot determine a parameter.
    """
    protocol = protocol or IdentificationProtocol()
    cancel_fn = cancel or (lambda: False)
    rows: list[list[float]] = []
    t0 = rig.now_s()
    index = 0
    for q0 in protocol.poses_rad:
        for axis in protocol.axes:
            _sweep(rig, protocol, q0, axis, index, rows, cancel_fn)
            index += 1
    samples = np.asarray(rows, dtype=np.float64).reshape(-1, _COLUMNS)
    joints = fit_transmission(rig, protocol, samples)
    return IdentificationResult(joints, protocol, samples, rig.now_s() - t0)


def _link_state(rig: Rig, protocol: IdentificationProtocol, samples: FloatArray) -> FloatArray:
    """Link angles from the carriage positions, (n, 2), rad."""
    sweeps = [(q, a) for q in protocol.poses_rad for a in protocol.axes]
    q_link = np.empty((samples.shape[0], 2))
    for i, (q0, axis) in enumerate(sweeps):
        sel = samples[:, 0] == i
        if not sel.any():
            continue
        u = np.array((1.0, 0.0) if axis is Axis.X else (0.0, 1.0))
        p = forward_kinematics(rig.geometry, np.asarray(q0)) + samples[sel, 1:2] * u
        q_link[sel] = inverse_kinematics(
            rig.geometry, p, branch=int(elbow_branch(np.asarray(q0))), q_near_rad=np.asarray(q0)
        )
    return q_link


def fit_transmission(
    rig: Rig, protocol: IdentificationProtocol, samples: FloatArray
) -> tuple[JointFit, JointFit]:
    """Fit both joints' transmissions to the sweep samples (see the module docstring).

    Raises:
        IdentificationError: too few samples loaded a joint, or moved it.
    """
    q_link = _link_state(rig, protocol, samples)
    f = samples[:, 8:10]
    jt = np.swapaxes(jacobian(rig.geometry, q_link), -1, -2)
    tau_link = -(jt @ f[..., None])[..., 0]
    q_m, qd_m, tau_cmd = samples[:, 2:4], samples[:, 4:6], samples[:, 6:8]
    sweep = samples[:, 0].astype(int)
    n_sweeps = int(sweep.max()) + 1 if sweep.size else 0
    fits = []
    for i in (0, 1):
        tau = tau_link[:, i]
        delta = q_m[:, i] - q_link[:, i]
        loaded = np.abs(tau) >= protocol.torque_threshold_nm
        # sweeps that load this joint get their own offset; the others are left out
        used = [s for s in range(n_sweeps) if np.sum(loaded & (sweep == s)) >= 20]
        sel = loaded & np.isin(sweep, used)
        if sel.sum() < 40 or not np.any(tau[sel] > 0) or not np.any(tau[sel] < 0):
            raise IdentificationError(
                f"joint {i + 1}: the sweeps did not load it in both directions beyond "
                f"{protocol.torque_threshold_nm:.1f} N m; sweep further or with higher gains"
            )
        design = np.column_stack(
            [tau[sel], np.sign(tau[sel])] + [(sweep[sel] == s).astype(float) for s in used]
        )
        coef, *_ = np.linalg.lstsq(design, delta[sel], rcond=None)
        resid = delta[sel] - design @ coef
        dof = max(1, int(sel.sum()) - design.shape[1])
        cov = float(resid @ resid) / dof * np.linalg.inv(design.T @ design)
        c, half_b = float(coef[0]), float(coef[1])
        # friction: the motor's torque minus the link's, while it turns
        moving = np.abs(qd_m[:, i]) >= protocol.min_speed_rad_per_s
        if moving.sum() < 20:
            raise IdentificationError(f"joint {i + 1}: the sweeps did not turn its motor")
        excess = tau_cmd[moving, i] - tau[moving]
        # a bias column: the wire's position quantum offsets q_des = q0 by up to 1.9e-4 rad
        fd = np.column_stack([np.sign(qd_m[moving, i]), qd_m[moving, i], np.ones(moving.sum())])
        fcoef, *_ = np.linalg.lstsq(fd, excess, rcond=None)
        fres = excess - fd @ fcoef
        fits.append(
            JointFit(
                transmission=JointTransmission(
                    compliance_rad_per_nm=max(c, 0.0),
                    backlash_rad=max(2.0 * half_b, 0.0),
                    coulomb_nm=max(float(fcoef[0]), 0.0),
                    viscous_nm_s_per_rad=max(float(fcoef[1]), 0.0),
                ),
                compliance_stderr_rad_per_nm=float(math.sqrt(max(cov[0, 0], 0.0))),
                deflection_rms_rad=float(np.sqrt(np.mean(resid**2))),
                friction_rms_nm=float(np.sqrt(np.mean(fres**2))),
                n_deflection=int(sel.sum()),
                n_friction=int(moving.sum()),
                torque_range_nm=float(np.max(np.abs(tau[sel]))),
            )
        )
    return fits[0], fits[1]
