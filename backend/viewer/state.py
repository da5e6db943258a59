"""What the 3D view is drawn from and what it submits (layer: backend viewer, pure values).

The service builds a :class:`ViewerState` from the control process's latest state snapshot (and
its own session state); the viewer never talks to the control loop. Everything the viewer
submits back is a validated :class:`PrescriptionRequest` handed to an injected callback.

Arrays are SI, base frame (see :mod:`hardware.arm.geometry`): X right, Y forward, origin at
the common motor axis.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from backend.exercises import ExerciseKind, ExerciseMode
from backend.stiffness import Method

FloatArray = NDArray[np.float64]
ForceSource = Literal["measured", "estimated"]


class SessionState(enum.StrEnum):
    """The session as the therapist sees it (banner colour follows it)."""

    NO_SESSION = "no_session"
    IDLE = "idle"  # session open, motors off / not armed
    ARMED = "armed"  # motors on, prescription being rendered
    ESTOPPED = "estopped"  # e-stop latched: safe state until recover + re-arm
    FAULT = "fault"  # a fault latched: safe state until acknowledged


def _pair(value: object, name: str) -> FloatArray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (2,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must hold two finite numbers, got {value!r}")
    arr.setflags(write=False)
    return arr


def _matrix(value: object, name: str) -> FloatArray:
    arr = np.array(value, dtype=np.float64)
    if arr.shape != (2, 2) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be a finite 2x2 matrix")
    arr.setflags(write=False)
    return arr


def _points(value: object, name: str) -> FloatArray:
    arr = np.array(value, dtype=np.float64).reshape(-1, 2)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must hold finite numbers")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class ExerciseView:
    """The running exercise as the view draws it (base frame, metres; from the control
    process's ``ExerciseStatus`` and the geometry the service builds from its spec).

    Attributes:
        kind: reach, trace or free exploration.
        mode: passive, assist-as-needed or active.
        targets_m: the distinct targets (reach) or the path's start (trace), shape (k, 2);
            (0, 2) for free exploration.
        paths_m: the drawn paths, each shape (n, 2) (n >= 2).
        target_radius_m: radius of a target disc (the reach tolerance), metres.
        p_ref_m: the spring's reference point now (2,), metres.
        p_cue_m: what the patient is shown now (the current target or the moving point of a
            traced path) (2,), or None between trials.
        elapsed_s / duration_s: time since the start and nominal length, seconds.
        k_scale: the stiffness scale commanded now, 0..1 of the prescription.
        assistance_k_scale: the assist-as-needed level (the ramp's target), 0..1.
        mean_k_scale: time-mean of the commanded scale so far, 0..1.
        assisted: the reference is leading the patient now.
        trial_index: the current trial (0-based), or None between trials.
        n_trials / trials_ended / trials_succeeded: progress through the trials.
        finished: all trials done.
        virtual_patient: a simulated patient performs it.
    """

    kind: ExerciseKind
    mode: ExerciseMode
    targets_m: FloatArray
    paths_m: tuple[FloatArray, ...]
    target_radius_m: float
    p_ref_m: FloatArray
    p_cue_m: FloatArray | None
    elapsed_s: float
    duration_s: float
    k_scale: float
    assistance_k_scale: float
    mean_k_scale: float
    assisted: bool
    trial_index: int | None
    n_trials: int
    trials_ended: int
    trials_succeeded: int
    finished: bool
    virtual_patient: bool

    def __post_init__(self) -> None:
        setter = object.__setattr__
        setter(self, "kind", ExerciseKind(self.kind))
        setter(self, "mode", ExerciseMode(self.mode))
        setter(self, "targets_m", _points(self.targets_m, "targets_m"))
        paths = tuple(_points(p, "paths_m") for p in self.paths_m)
        if any(p.shape[0] < 2 for p in paths):
            raise ValueError("every path in paths_m needs at least two points")
        setter(self, "paths_m", paths)
        setter(self, "p_ref_m", _pair(self.p_ref_m, "p_ref_m"))
        if self.p_cue_m is not None:
            setter(self, "p_cue_m", _pair(self.p_cue_m, "p_cue_m"))
        for name in (
            "target_radius_m",
            "elapsed_s",
            "duration_s",
            "k_scale",
            "assistance_k_scale",
            "mean_k_scale",
        ):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be finite")
        if self.target_radius_m <= 0.0:
            raise ValueError("target_radius_m must be positive")


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class ViewerState:
    """One snapshot of everything the view shows.

    Attributes:
        t_monotonic_s: when the state was sampled (``time.monotonic()``), seconds.
        q_rad: joint angles (theta1, theta2), shape (2,), radians.
        q0_rad: reference configuration of the active prescription (2,), or None.
        k_target_n_per_m: requested Cartesian stiffness (2, 2), N/m, or None.
        k_achieved_n_per_m: stiffness the joint gains really give at q0 (2, 2), N/m, or None.
        force_n: endpoint force (2,), newtons, base frame: the force the patient applies on
            the endpoint (+K (p - p0) for an ideal spring).
        force_source: "measured" (F/T sensor) or "estimated" (from joint torques).
        method: mapping method of the active prescription, or None.
        d_m: predicted endpoint displacement of the prescription (2,), metres, or None.
        session_state: the session (banner colour).
        alarms: active alarm texts (latched faults etc.), shown in the banner.
        hand_target_m: simulated patient's hand position (2,), metres, or None.
        simulated: True when the arm is the simulator (enables the draggable hand).
        exercise: the running (or last finished) exercise of the session, or None.
    """

    t_monotonic_s: float
    q_rad: FloatArray
    q0_rad: FloatArray | None = None
    k_target_n_per_m: FloatArray | None = None
    k_achieved_n_per_m: FloatArray | None = None
    force_n: FloatArray = field(default_factory=lambda: np.zeros(2))
    force_source: ForceSource = "estimated"
    method: Method | None = None
    d_m: FloatArray | None = None
    session_state: SessionState = SessionState.NO_SESSION
    alarms: tuple[str, ...] = ()
    hand_target_m: FloatArray | None = None
    simulated: bool = False
    exercise: ExerciseView | None = None

    def __post_init__(self) -> None:
        if not math.isfinite(self.t_monotonic_s):
            raise ValueError("t_monotonic_s must be finite")
        setter = object.__setattr__
        setter(self, "q_rad", _pair(self.q_rad, "q_rad"))
        setter(self, "force_n", _pair(self.force_n, "force_n"))
        for name in ("q0_rad", "d_m", "hand_target_m"):
            value = getattr(self, name)
            if value is not None:
                setter(self, name, _pair(value, name))
        for name in ("k_target_n_per_m", "k_achieved_n_per_m"):
            value = getattr(self, name)
            if value is not None:
                setter(self, name, _matrix(value, name))
        if self.force_source not in ("measured", "estimated"):
            raise ValueError(
                f"force_source must be 'measured' or 'estimated', got {self.force_source!r}"
            )


Axis = Literal["+x", "+y", "-x", "-y"]

#: Unit direction of each predicted-displacement axis, base frame.
AXIS_UNIT: dict[str, tuple[float, float]] = {
    "+x": (1.0, 0.0),
    "-x": (-1.0, 0.0),
    "+y": (0.0, 1.0),
    "-y": (0.0, -1.0),
}


@dataclass(frozen=True, slots=True, kw_only=True)
class PrescriptionRequest:
    """A prescription as the viewer's controls describe it (already validated and clamped).

    Attributes:
        k1_n_per_m: principal stiffness along the ellipse's first axis ("k_x" at 0 deg), N/m.
        k2_n_per_m: principal stiffness along the second axis ("k_y" at 0 deg), N/m.
        angle_rad: rotation of the first axis from +X, counter-clockwise, radians.
        method: the mapping method.
        d_m: predicted endpoint displacement (2,), metres (paper/secant; for hybrid the
            direction of the force profile).
    """

    k1_n_per_m: float
    k2_n_per_m: float
    angle_rad: float
    method: Method
    d_m: tuple[float, float]

    def k_n_per_m(self) -> FloatArray:
        """K = R diag(k1, k2) R^T, N/m, shape (2, 2)."""
        c, s = math.cos(self.angle_rad), math.sin(self.angle_rad)
        r = np.array([[c, -s], [s, c]])
        k: FloatArray = r @ np.diag([self.k1_n_per_m, self.k2_n_per_m]) @ r.T
        return 0.5 * (k + k.T)


@dataclass(frozen=True, slots=True)
class ApplyResult:
    """What the service answered to an Apply: accepted, or refused with a reason to show."""

    ok: bool
    message: str = ""
