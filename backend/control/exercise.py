"""Exercises in the control process: the moving, softening spring (layer: backend control).

An :class:`ExerciseController` runs an :class:`~backend.exercises.ExerciseRunner` on top of the
active stiffness prescription. Every cycle the runner gives the spring's reference point p_ref
and a stiffness scale k ∈ [0, k_scale_max ≤ 1]; the controller renders

* ``hybrid``: the Cartesian spring k·K about p_ref exactly — Kp = k·Kp_rx about
  q_ref = IK(p_ref) (on the prescription's elbow branch, continuous), plus the hybrid
  feed-forward for k·K about q_ref at the measured q;
* ``paper`` / ``secant``: Kp = k·Kp_rx about q_ref (the joint-space spring the method maps;
  its Cartesian stiffness follows the Jacobian along the path, as the method's does anywhere).

Damping scales with √k (Kd = 2ζ√(Kp·I) keeps its damping ratio). The command then goes through
the supervisor's per-cycle limits like any other; the runner's own limits keep the reference
from jumping (speed, acceleration) and the scale from stepping (ramp), and it only softens.

The workspace of an exercise (:func:`workspace_check`): reachable on the prescription's
branch, inside the (patient-tightened) virtual walls, and at least ``MIN_SINGULARITY_MARGIN_RAD``
from the singular set. A reference the inverse kinematics cannot reach (it cannot happen for a
checked exercise, but the hand can wander in free exploration) holds the last good q_ref.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from backend.control.arm import JointCommand
from backend.control.config import SafetyLimits
from backend.control.controllers import ControlMode, Prescription
from backend.control.estimator import ArmState
from backend.control.messages import ExercisePhase
from backend.exercises import EventKind as RunnerEvent
from backend.exercises import (
    Exercise,
    ExerciseKind,
    ExerciseMode,
    ExerciseRunner,
    ExerciseSpec,
    ReferenceCommand,
    ReferenceLimits,
    VirtualPatient,
    VirtualPatientParams,
    line_path,
    trace,
)
from backend.exercises import Prescription as RunnerPrescription
from backend.stiffness import hybrid_feedforward_nm
from hardware.arm import ArmGeometry, forward_kinematics

__all__ = [
    "MIN_SINGULARITY_MARGIN_RAD",
    "RETURN_SPEED_M_PER_S",
    "ExerciseController",
    "glide_controller",
    "reference_limits",
    "workspace_check",
]

#: Closest an exercise's path may come to the singular set θ1 − θ2 = ±90°, rad.
MIN_SINGULARITY_MARGIN_RAD = math.radians(10.0)
#: Highest reference speed an exercise may command, m/s (also ≤ half the endpoint speed limit).
MAX_REFERENCE_SPEED_M_PER_S = 0.25
#: Speed of the glide to the prescription's reference point (after an exercise, or to a
#: prescription whose reference point is away from the hand), m/s.
RETURN_SPEED_M_PER_S = 0.05
#: Closer than this to the reference point, a stopped exercise hands over at once, m.
RETURN_DONE_M = 1e-3
#: A new prescription whose reference point is farther than this from the hand is glided to
#: (never pulled in by the ramp alone: K·d would be felt at once), m.
GLIDE_IN_MIN_M = 0.01


def ik_scalar(
    geometry: ArmGeometry, x_m: float, y_m: float, branch: float, q_near_rad: tuple[float, float]
) -> tuple[float, float] | None:
    """Closed-form IK of one point on a branch, whole turns nearest ``q_near_rad``; None when
    unreachable (plain floats: this runs every cycle)."""
    l1, l2 = geometry.l1_m, geometry.l2_m
    c = (x_m * x_m + y_m * y_m - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)
    if not -1.0 <= c <= 1.0:
        return None
    s = branch * math.sqrt(1.0 - c * c)
    t1 = math.atan2(y_m, x_m) - math.atan2(l2 * s, l1 + l2 * c)
    t2 = t1 + math.atan2(s, c) - 0.5 * math.pi
    two_pi = 2.0 * math.pi
    t1 += two_pi * round((q_near_rad[0] - t1) / two_pi)
    t2 += two_pi * round((q_near_rad[1] - t2) / two_pi)
    return (t1, t2)


def branch_of(q_rad: tuple[float, float]) -> float:
    """+1 where cos(θ1 − θ2) ≥ 0 (det J > 0), else −1."""
    return 1.0 if math.cos(q_rad[0] - q_rad[1]) >= 0.0 else -1.0


def workspace_check(
    geometry: ArmGeometry, limits: SafetyLimits, q_branch_rad: tuple[float, float]
) -> Callable[[float, float], bool]:
    """Whether an endpoint point (x, y) m may be part of an exercise (module docstring)."""
    branch = branch_of(q_branch_rad)
    lo, hi = limits.q_min_rad, limits.q_max_rad
    min_cos = math.sin(MIN_SINGULARITY_MARGIN_RAD)

    def ok(x_m: float, y_m: float) -> bool:
        q = ik_scalar(geometry, x_m, y_m, branch, q_branch_rad)
        if q is None:
            return False
        if not (lo[0] <= q[0] <= hi[0] and lo[1] <= q[1] <= hi[1]):
            return False
        return abs(math.cos(q[0] - q[1])) >= min_cos

    return ok


def reference_limits(limits: SafetyLimits) -> ReferenceLimits:
    """The reference point's limits under the active safety limits."""
    return ReferenceLimits(
        speed_m_per_s=min(MAX_REFERENCE_SPEED_M_PER_S, 0.5 * limits.endpoint_speed_max_m_per_s)
    )


class ExerciseController:
    """A stiffness prescription whose spring the exercise runner moves and scales.

    Args:
        geometry: the arm.
        prescription: the active (checked) stiffness prescription.
        spec: the exercise; ``exercise`` is built from it by the caller (checked workspace).
        runner: the runner of ``exercise``.
        virtual_patient: simulation only: the patient who performs it, or None.
    """

    def __init__(
        self,
        geometry: ArmGeometry,
        prescription: Prescription,
        spec: ExerciseSpec,
        exercise: Exercise,
        runner: ExerciseRunner,
        *,
        virtual_patient: VirtualPatientParams | None = None,
        returning: bool = False,
    ) -> None:
        self.prescription = prescription
        self.returning = returning
        """A glide back to the prescription's reference point after a stopped exercise (not an
        exercise of the patient's: no status, no trials recorded, no events)."""
        self.spec = spec
        self.exercise = exercise
        self.runner = runner
        self.mode: ControlMode = prescription.mode
        self.patient = None if virtual_patient is None else VirtualPatient(virtual_patient)
        self._geometry = geometry
        self._branch = branch_of(prescription.q0_rad)
        self._q_ref = prescription.q0_rad
        self._k = prescription.k_n_per_m
        self._t_s: float | None = None
        self.last: ReferenceCommand | None = None
        self.pending_events: list[tuple[ExercisePhase, str]] = []
        """Exercise events not yet emitted: (what, the message for people)."""
        self.trials_ended = 0
        self.trials_succeeded = 0
        self.ik_misses = 0

    @property
    def q_ref_rad(self) -> tuple[float, float]:
        """The joint-space reference of the latest cycle, rad."""
        return self._q_ref

    def command(self, state: ArmState) -> JointCommand:
        """Step the runner at the reading's time and render its spring (module docstring)."""
        t_s = state.t_monotonic_s
        if self._t_s is not None and t_s <= self._t_s and self.last is not None:
            rc = self.last  # the same cycle asked twice (a ramp blends two laws): same answer
        else:
            rc = self.runner.step(t_s, state.p_m)
            self._t_s = t_s
            self.last = rc
            if rc.events:
                self._note(rc)
        q_ref = ik_scalar(self._geometry, rc.p_ref_m[0], rc.p_ref_m[1], self._branch, self._q_ref)
        if q_ref is None:
            self.ik_misses += 1
        else:
            self._q_ref = q_ref
        k = rc.k_scale
        p = self.prescription
        kp = (k * p.kp_nm_per_rad[0], k * p.kp_nm_per_rad[1])
        root = math.sqrt(k)
        kd = (root * p.kd_nms_per_rad[0], root * p.kd_nms_per_rad[1])
        if self.mode is ControlMode.STIFFNESS_HYBRID:
            (a, b), (c, d) = self._k
            k_now = ((k * a, k * b), (k * c, k * d))
            ff = hybrid_feedforward_nm(self._geometry, k_now, self._q_ref, kp, state.q_rad)
            return JointCommand(
                q_des_rad=self._q_ref,
                kp_nm_per_rad=kp,
                kd_nms_per_rad=kd,
                tau_ff_nm=(float(ff[0]), float(ff[1])),
            )
        return JointCommand(q_des_rad=self._q_ref, kp_nm_per_rad=kp, kd_nms_per_rad=kd)

    def patient_force_n(self, state: ArmState) -> tuple[float, float] | None:
        """The virtual patient's hand force this cycle (None without one)."""
        if self.patient is None:
            return None
        cue = None if self.last is None else self.last.p_cue_m
        out = self.patient.step(state.t_monotonic_s, state.p_m, state.pd_m_per_s, cue)
        return out.force_n

    def _note(self, rc: ReferenceCommand) -> None:
        if self.returning:
            return
        for ev in rc.events:
            trial = "" if ev.trial_index is None else f" {ev.trial_index + 1}"
            kind = ev.kind
            if kind is RunnerEvent.TRIAL_ENDED:
                self.trials_ended += 1
                self.trials_succeeded += int(bool(ev.success))
                if self.spec.mode is ExerciseMode.PASSIVE:
                    # Moved by the arm: completion, not the patient's success.
                    text = f"trial{trial} {'completed' if ev.success else 'not completed'}"
                    if not ev.success:
                        text += f" ({ev.reason})"
                else:
                    verdict = "succeeded" if ev.success else "did not succeed"
                    share = f"assisted {100 * (ev.assisted_share or 0.0):.0f} % of the time"
                    # The reason may already say the share (too much assistance): once only.
                    text = (
                        f"trial{trial} {verdict}: {ev.reason}"
                        if ev.reason.startswith("assisted")
                        else f"trial{trial} {verdict}: {ev.reason} ({share})"
                    )
                self.pending_events.append((ExercisePhase.TRIAL_ENDED, text))
            elif kind is RunnerEvent.ASSISTANCE_ADAPTED:
                self.pending_events.append(
                    (
                        ExercisePhase.ASSISTANCE_ADAPTED,
                        f"assistance adapted after trial{trial}: stiffness "
                        f"{100 * (ev.k_scale_from or 0.0):.0f} % → "
                        f"{100 * (ev.k_scale_to or 0.0):.0f} % of the prescription ({ev.reason})",
                    )
                )
            elif kind is RunnerEvent.FINISHED:
                self.pending_events.append((ExercisePhase.FINISHED, "exercise finished"))
            elif kind is RunnerEvent.TARGET_APPEARED and ev.p_target_m is not None:
                x, y = ev.p_target_m
                self.pending_events.append(
                    (
                        ExercisePhase.TARGET,
                        f"trial{trial}: target at x {100 * x:.1f} cm, y {100 * y:.1f} cm",
                    )
                )


def glide_controller(
    geometry: ArmGeometry,
    prescription: Prescription,
    limits: SafetyLimits,
    p_from_m: tuple[float, float],
    *,
    done_m: float = RETURN_DONE_M,
) -> ExerciseController | None:
    """The glide from ``p_from_m`` to the prescription's reference point at
    ``RETURN_SPEED_M_PER_S`` (passive; the prescription's full stiffness at the end, where its
    law equals the prescription's). None when already within ``done_m`` of it.

    Raises:
        ExerciseError: the straight line leaves the exercise workspace (``workspace_check``).
    """
    q0 = prescription.q0_rad
    x0, y0 = (float(v) for v in forward_kinematics(geometry, np.asarray(q0)))
    if math.dist(p_from_m, (x0, y0)) < done_m:
        return None
    exercise = trace(
        line_path(p_from_m, (x0, y0)),
        workspace_ok=workspace_check(geometry, limits, q0),
        speed_m_per_s=RETURN_SPEED_M_PER_S,
        lead_in_s=0.0,
    )
    runner = ExerciseRunner(
        exercise,
        RunnerPrescription(mode=ExerciseMode.PASSIVE),
        limits=reference_limits(limits),
    )
    spec = ExerciseSpec(
        kind=ExerciseKind.TRACE,
        mode=ExerciseMode.PASSIVE,
        centre_m=(x0, y0),
        speed_m_per_s=RETURN_SPEED_M_PER_S,
    )
    return ExerciseController(geometry, prescription, spec, exercise, runner, returning=True)
