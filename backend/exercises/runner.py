"""The exercise runner the control loop calls every cycle (layer: backend exercises, pure).

``ExerciseRunner.step(t_s, p_m) -> ReferenceCommand(p_ref_m, k_scale, events, ...)``: the
reference point of the endpoint spring and the scale (0..1) of the prescribed stiffness. The
control process multiplies its (therapist-set, clinic-capped) endpoint stiffness by ``k_scale``
and applies all of its own limits as for any command; the runner only ever softens.

Modes (``ExerciseMode``), with s the arc length along the current leg's path:

* PASSIVE: the reference follows the nominal schedule s_nom(τ) (the prescribed timing/speed);
  k = ``k_scale_max``; every cycle of a leg counts as assisted.
* ASSIST_AS_NEEDED: the patient's progress s_p is the nearest path point to the hand (searched
  in a window around the last progress). The reference is at s_ref = max(s_p, s_nom - lag),
  lag = ``lag_tolerance_m``: at the patient's own progress (the spring then only pulls back
  toward the path) while they keep up, and leading them, ``lag`` behind the schedule, once they
  fall behind by more than that or stall (assisted while s_nom - lag > s_p). At the end of
  each leg (trial) the assistance adapts: success = progress reached the end (within
  ``reach_tolerance_m``) with an assisted share <= ``success_assisted_share``; success lowers
  the stiffness scale by ``k_step_down``, failure raises it by ``k_step_up``, always within
  [``k_scale_min``, ``k_scale_max``]; every change is an ASSISTANCE_ADAPTED event.
* ACTIVE: no reference motion of its own: the reference is the nearest path point (s_ref = s_p),
  so the spring resists only the deviation away from the path; k = ``k_scale_max``.
* Free exploration (``ExerciseKind.FREE``) in any mode: the reference follows the hand and
  k ramps to 0 (the arm is free; the control process's virtual walls still hold).

Safety (SAFETY rules 4-5): the reference starts at the hand on the first step and moves only
through ``ReferenceLimiter`` (speed and acceleration limits, capped time step: it never
jumps); k starts at 0 and moves only through ``RampLimiter``. Non-finite inputs raise
``ExerciseError`` (the control process treats that as a fault); outputs are always finite. A
new exercise or mode is a new runner: nothing of a previous command carries over.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

from backend.exercises.limiter import RampLimiter, ReferenceLimiter, ReferenceLimits
from backend.exercises.plan import Exercise, ExerciseError, ExerciseKind, Leg, Timing

#: Progress search window behind / ahead of the last progress, metres of arc length.
SEARCH_BACK_M = 0.02
SEARCH_AHEAD_M = 0.05


class ExerciseMode(StrEnum):
    PASSIVE = "passive"
    ASSIST_AS_NEEDED = "assist_as_needed"
    ACTIVE = "active"


@dataclass(frozen=True, slots=True)
class Prescription:
    """The therapist's prescription of an exercise run (caps and assist-as-needed rule).

    Attributes:
        mode: passive, assist-as-needed or active.
        k_scale_max: cap of the stiffness scale (<= 1: never above the prescribed stiffness).
        k_scale_min: floor of the assist-as-needed scale.
        k_scale_initial: assist-as-needed starting scale (None: k_scale_max).
        k_step_down / k_step_up: change of the scale after a successful / failed trial.
        lag_tolerance_m: how far behind the schedule the patient may fall before the reference
            leads (assist-as-needed), metres of arc length.
        success_assisted_share: highest assisted share of a successful trial.
        reach_tolerance_m: progress within this of a leg's end counts as reaching it.
    """

    mode: ExerciseMode
    k_scale_max: float = 1.0
    k_scale_min: float = 0.2
    k_scale_initial: float | None = None
    k_step_down: float = 0.1
    k_step_up: float = 0.1
    lag_tolerance_m: float = 0.02
    success_assisted_share: float = 0.2
    reach_tolerance_m: float = 0.01

    def __post_init__(self) -> None:
        k0 = self.k_scale_max if self.k_scale_initial is None else self.k_scale_initial
        if not (0.0 <= self.k_scale_min <= k0 <= self.k_scale_max <= 1.0):
            raise ValueError("need 0 <= k_scale_min <= k_scale_initial <= k_scale_max <= 1")
        for name in ("k_step_down", "k_step_up", "lag_tolerance_m", "reach_tolerance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and non-negative, got {v}")
        if not 0.0 <= self.success_assisted_share <= 1.0:
            raise ValueError("success_assisted_share must be within [0, 1]")

    @property
    def k_scale_start(self) -> float:
        return self.k_scale_max if self.k_scale_initial is None else self.k_scale_initial


class EventKind(StrEnum):
    STARTED = "started"
    TARGET_APPEARED = "target_appeared"
    TRIAL_ENDED = "trial_ended"
    ASSISTANCE_ADAPTED = "assistance_adapted"
    FINISHED = "finished"


@dataclass(frozen=True, slots=True)
class ExerciseEvent:
    """Something the control process logs (black box event log) and the service shows.

    Attributes:
        t_s: the step's time (the caller's monotonic clock), s.
        kind: what happened.
        trial_index: the leg (trial) concerned, or None.
        p_target_m: the target that appeared (TARGET_APPEARED), base frame, m.
        success / assisted_share: the trial's result (TRIAL_ENDED, ASSISTANCE_ADAPTED).
        k_scale_from / k_scale_to: the assistance change (ASSISTANCE_ADAPTED).
        reason: why, in words.
    """

    t_s: float
    kind: EventKind
    trial_index: int | None = None
    p_target_m: tuple[float, float] | None = None
    success: bool | None = None
    assisted_share: float | None = None
    k_scale_from: float | None = None
    k_scale_to: float | None = None
    reason: str = ""


@dataclass(frozen=True, slots=True)
class ReferenceCommand:
    """The runner's output for one control cycle.

    Attributes:
        p_ref_m: reference point of the endpoint spring, base frame, (x, y) metres.
        k_scale: scale of the prescribed endpoint stiffness, 0..k_scale_max.
        events: what happened this cycle (usually empty).
        assisted: the reference is leading the patient (record it: outcome "share assisted").
        p_cue_m: what the patient is shown: the current target (reach), the moving nominal
            point (trace), None (free exploration).
        trial_index: the current leg, None during the lead-in and for free exploration.
        finished: the exercise has ended (the reference holds at the last target).
    """

    p_ref_m: tuple[float, float]
    k_scale: float
    events: tuple[ExerciseEvent, ...]
    assisted: bool
    p_cue_m: tuple[float, float] | None
    trial_index: int | None
    finished: bool


def check_limits(exercise: Exercise, limits: ReferenceLimits) -> None:
    """Refuse an exercise whose nominal motion exceeds the reference limits (ExerciseError)."""
    for k, leg in enumerate(exercise.legs):
        if leg.peak_speed_m_per_s > limits.speed_m_per_s:
            raise ExerciseError(
                f"leg {k}: nominal peak speed {leg.peak_speed_m_per_s:.3f} m/s exceeds the "
                f"reference speed limit {limits.speed_m_per_s:.3f} m/s"
            )
        if leg.timing is Timing.MINIMUM_JERK and leg.peak_accel_m_per_s2 > limits.accel_m_per_s2:
            raise ExerciseError(
                f"leg {k}: nominal peak acceleration {leg.peak_accel_m_per_s2:.3f} m/s² exceeds "
                f"the reference acceleration limit {limits.accel_m_per_s2:.3f} m/s²"
            )


class ExerciseRunner:
    """Runs one exercise in one mode (module docstring). Not thread-safe; one per control loop."""

    def __init__(
        self,
        exercise: Exercise,
        prescription: Prescription,
        *,
        limits: ReferenceLimits,
    ) -> None:
        check_limits(exercise, limits)
        self.exercise = exercise
        self.prescription = prescription
        self.limits = limits
        self._ref: ReferenceLimiter | None = None
        self._k = RampLimiter(limits, 0.0)
        self._k_aan = prescription.k_scale_start
        self._t0_s = 0.0
        self._t_last_s = 0.0
        self._leg = -1  # index of the last leg whose target appeared
        self._trial_open = False
        self._trial_time_s = 0.0
        self._trial_assisted_s = 0.0
        self._trial_max_s_m = 0.0
        self._s_patient_m = 0.0
        self._assisted = False
        self._finished = False
        self._k_integral = 0.0

    @property
    def assistance_k_scale(self) -> float:
        """The current assist-as-needed level (target of the ramp), 0..1."""
        return self._k_aan

    @property
    def mean_k_scale(self) -> float:
        """Time-mean of the commanded k_scale so far (the session's assistance level)."""
        elapsed = self._t_last_s - self._t0_s
        return self._k_integral / elapsed if elapsed > 0.0 else 0.0

    @property
    def finished(self) -> bool:
        return self._finished

    @property
    def elapsed_s(self) -> float:
        """Time since the first step, s."""
        return self._t_last_s - self._t0_s

    def step(self, t_s: float, p_m: Sequence[float]) -> ReferenceCommand:
        """One control cycle: the hand's position p_m (x, y) m at monotonic time t_s."""
        x, y = float(p_m[0]), float(p_m[1])
        if not (math.isfinite(t_s) and math.isfinite(x) and math.isfinite(y)):
            raise ExerciseError("non-finite time or hand position")
        events: list[ExerciseEvent] = []
        if self._ref is None:
            self._ref = ReferenceLimiter(self.limits, x, y)
            self._t0_s = self._t_last_s = t_s
            events.append(ExerciseEvent(t_s, EventKind.STARTED))
        if t_s < self._t_last_s:
            raise ExerciseError("time went backwards")
        dt_s = t_s - self._t_last_s
        self._t_last_s = t_s
        self._k_integral += self._k.value * dt_s
        if self._trial_open:
            self._trial_time_s += dt_s
            self._trial_assisted_s += dt_s if self._assisted else 0.0
        tau_s = t_s - self._t0_s
        self._advance(tau_s, t_s, events)

        legs = self.exercise.legs
        cue: tuple[float, float] | None = None
        if self.exercise.kind is ExerciseKind.FREE or not legs:
            desired, k_target, assisted = (x, y), 0.0, False
        else:
            leg = legs[max(self._leg, 0)]
            s_nom = leg.s_nominal_m(tau_s) if self._leg >= 0 else 0.0
            s_p, _ = leg.path.nearest(
                x,
                y,
                s_lo_m=self._s_patient_m - SEARCH_BACK_M,
                s_hi_m=self._s_patient_m + SEARCH_AHEAD_M,
            )
            self._s_patient_m = s_p
            if self._trial_open:
                self._trial_max_s_m = max(self._trial_max_s_m, s_p)
            s_ref, assisted = self._reference_progress(s_nom, s_p)
            if self._finished:
                s_ref, assisted = leg.path.length_m, False
            desired = leg.path.point_at(s_ref)
            k_target = self._k_target()
            if self.exercise.kind is ExerciseKind.TRACE and not self._finished:
                cue = leg.path.point_at(s_nom)
            else:
                cue = leg.p_target_m if self._leg >= 0 else leg.path.start_m

        p_ref = self._ref.step(desired[0], desired[1], dt_s)
        k = self._k.step(k_target, dt_s)
        self._assisted = assisted
        if not (math.isfinite(p_ref[0]) and math.isfinite(p_ref[1]) and math.isfinite(k)):
            raise ExerciseError("internal error: non-finite reference")  # never a command
        return ReferenceCommand(
            p_ref_m=p_ref,
            k_scale=k,
            events=tuple(events) if events else (),
            assisted=assisted,
            p_cue_m=cue,
            trial_index=self._leg if self._leg >= 0 and not self._finished else None,
            finished=self._finished,
        )

    def _k_target(self) -> float:
        if self.prescription.mode is ExerciseMode.ASSIST_AS_NEEDED:
            return self._k_aan
        return self.prescription.k_scale_max

    def _reference_progress(self, s_nom: float, s_p: float) -> tuple[float, bool]:
        mode = self.prescription.mode
        if mode is ExerciseMode.PASSIVE:
            return s_nom, self._leg >= 0
        if mode is ExerciseMode.ACTIVE:
            return s_p, False
        s_lead = s_nom - self.prescription.lag_tolerance_m
        return (s_lead, True) if s_lead > s_p else (s_p, False)

    def _advance(self, tau_s: float, t_s: float, events: list[ExerciseEvent]) -> None:
        """Close ended trials, show appeared targets, finish: in time order."""
        legs = self.exercise.legs
        while True:
            if self._trial_open and tau_s >= legs[self._leg].t_next_s:
                self._close_trial(t_s, legs[self._leg], events)
            elif not self._trial_open and self._leg + 1 < len(legs):
                nxt = legs[self._leg + 1]
                if tau_s < nxt.t_start_s:
                    break
                self._leg += 1
                self._trial_open = True
                self._trial_time_s = self._trial_assisted_s = self._trial_max_s_m = 0.0
                self._s_patient_m = 0.0
                self._assisted = False
                events.append(
                    ExerciseEvent(
                        t_s, EventKind.TARGET_APPEARED, self._leg, p_target_m=nxt.p_target_m
                    )
                )
            else:
                break
        if not self._finished and tau_s >= self.exercise.t_total_s:
            self._finished = True
            events.append(ExerciseEvent(t_s, EventKind.FINISHED))

    def _close_trial(self, t_s: float, leg: Leg, events: list[ExerciseEvent]) -> None:
        p = self.prescription
        self._trial_open = False
        share = self._trial_assisted_s / self._trial_time_s if self._trial_time_s > 0 else 0.0
        reached = self._trial_max_s_m >= leg.path.length_m - p.reach_tolerance_m
        if p.mode is ExerciseMode.PASSIVE:
            # The arm moves the hand: a trial is graded by completion, not by the patient's
            # own effort (every moment of a passive trial is assisted).
            success = reached
            reason = "completed" if reached else "target not reached"
        else:
            success = reached and share <= p.success_assisted_share
            if not reached:
                reason = "target not reached"
            elif not success:
                reason = (
                    f"assisted {100 * share:.0f} % of the time, more than the "
                    f"{100 * p.success_assisted_share:.0f} % allowed"
                )
            else:
                reason = "reached with little assistance"
        events.append(
            ExerciseEvent(
                t_s,
                EventKind.TRIAL_ENDED,
                self._leg,
                success=success,
                assisted_share=share,
                reason=reason,
            )
        )
        if p.mode is not ExerciseMode.ASSIST_AS_NEEDED:
            return
        old = self._k_aan
        proposed = old - p.k_step_down if success else old + p.k_step_up
        # Rounded so that repeated steps land exactly on the caps (no 1e-16 "adaptations").
        new = round(min(max(proposed, p.k_scale_min), p.k_scale_max), 9)
        if new != old:
            self._k_aan = new
            events.append(
                ExerciseEvent(
                    t_s,
                    EventKind.ASSISTANCE_ADAPTED,
                    self._leg,
                    success=success,
                    assisted_share=share,
                    k_scale_from=old,
                    k_scale_to=new,
                    reason=reason,
                )
            )
