"""A virtual patient that performs exercises in simulation (layer: backend exercises, pure).

Reaching model: the patient sees a goal (the runner's ``ReferenceCommand.p_cue_m``: the
current target, or the moving cue of a traced path). When the goal moves by more than
``retarget_distance_m`` from the one they are heading for, they re-plan after their reaction
time: a minimum-jerk movement from where their intention is then to the goal, lasting
max(``min_movement_time_s``, distance / ``mean_speed_m_per_s``). Their muscles pull the hand
toward that intention like a spring-damper:

    F = (1 - weakness) [K (p_int - p) + B (v_int - v)] + noise,   noise ~ N(0, σ² I)

``weakness`` in [0, 1] scales the voluntary force (0 healthy, 1 no voluntary force); the noise
(σ = ``noise_force_n``) comes from a seeded generator, so a run is reproducible. The model
returns both the force on the endpoint (for a force-driven plant) and the intended position
(for a position-driven one). Plain floats per step; no allocation beyond the output.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.exercises.minimum_jerk import minimum_jerk_fraction


@dataclass(frozen=True, slots=True)
class VirtualPatientParams:
    """Parameters of the virtual patient (module docstring)."""

    weakness: float = 0.0
    reaction_time_s: float = 0.25
    min_movement_time_s: float = 0.4
    mean_speed_m_per_s: float = 0.1
    stiffness_n_per_m: float = 300.0
    damping_n_s_per_m: float = 30.0
    noise_force_n: float = 0.0
    retarget_distance_m: float = 0.005
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 <= self.weakness <= 1.0:
            raise ValueError("weakness must be within [0, 1]")
        for name in ("reaction_time_s", "noise_force_n", "stiffness_n_per_m", "damping_n_s_per_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"{name} must be finite and non-negative, got {v}")
        for name in ("min_movement_time_s", "mean_speed_m_per_s", "retarget_distance_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {v}")


@dataclass(frozen=True, slots=True)
class PatientOutput:
    """The patient's action this step.

    Attributes:
        force_n: voluntary force on the endpoint, base frame, (x, y) newtons.
        p_desired_m: the intended hand position, base frame, (x, y) metres.
    """

    force_n: tuple[float, float]
    p_desired_m: tuple[float, float]


@dataclass(slots=True)
class _Plan:
    t_start_s: float
    duration_s: float
    x0: float
    y0: float
    x1: float
    y1: float


class VirtualPatient:
    """The reaching model of the module docstring; one instance per simulated patient."""

    __slots__ = ("_active", "_goal", "_pending", "_rng", "params")

    def __init__(self, params: VirtualPatientParams) -> None:
        self.params = params
        self._rng = np.random.default_rng(params.seed)
        self._active: _Plan | None = None
        self._pending: tuple[float, float, float] | None = None  # (t_start_s, x_goal, y_goal)
        self._goal: tuple[float, float] | None = None

    def intention(self, t_s: float) -> tuple[float, float, float, float] | None:
        """Intended position and velocity (x, y, vx, vy) at t, or None before any plan."""
        plan = self._active
        if plan is None:
            return None
        tau = (t_s - plan.t_start_s) / plan.duration_s
        s = minimum_jerk_fraction(tau)
        u = min(max(tau, 0.0), 1.0)
        ds = 30.0 * u * u * (1.0 - u) ** 2 / plan.duration_s
        dx, dy = plan.x1 - plan.x0, plan.y1 - plan.y0
        return plan.x0 + s * dx, plan.y0 + s * dy, ds * dx, ds * dy

    def step(
        self,
        t_s: float,
        p_m: Sequence[float],
        v_m_per_s: Sequence[float],
        goal_m: Sequence[float] | None,
    ) -> PatientOutput:
        """The patient's force and intention at time t, given the hand's state and the goal."""
        x, y = float(p_m[0]), float(p_m[1])
        vx, vy = float(v_m_per_s[0]), float(v_m_per_s[1])
        prm = self.params
        if goal_m is not None:
            gx, gy = float(goal_m[0]), float(goal_m[1])
            ref = self._goal
            if ref is None or math.hypot(gx - ref[0], gy - ref[1]) > prm.retarget_distance_m:
                self._goal = (gx, gy)
                start_s = t_s + prm.reaction_time_s if self._pending is None else self._pending[0]
                self._pending = (start_s, gx, gy)
        if self._pending is not None and t_s >= self._pending[0]:
            start_s, gx, gy = self._pending
            now = self.intention(start_s)
            x0, y0 = (x, y) if now is None else (now[0], now[1])
            distance_m = math.hypot(gx - x0, gy - y0)
            duration_s = max(prm.min_movement_time_s, distance_m / prm.mean_speed_m_per_s)
            self._active = _Plan(start_s, duration_s, x0, y0, gx, gy)
            self._pending = None
        intent = self.intention(t_s)
        xi, yi, vxi, vyi = (x, y, 0.0, 0.0) if intent is None else intent
        gain = 1.0 - prm.weakness
        fx = gain * (prm.stiffness_n_per_m * (xi - x) + prm.damping_n_s_per_m * (vxi - vx))
        fy = gain * (prm.stiffness_n_per_m * (yi - y) + prm.damping_n_s_per_m * (vyi - vy))
        if prm.noise_force_n > 0.0:
            nx, ny = self._rng.normal(0.0, prm.noise_force_n, 2)
            fx, fy = fx + float(nx), fy + float(ny)
        return PatientOutput(force_n=(fx, fy), p_desired_m=(xi, yi))
