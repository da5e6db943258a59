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
