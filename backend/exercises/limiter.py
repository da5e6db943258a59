"""Speed- and acceleration-limited motion of the reference point (layer: backend exercises).

SAFETY rules 4-5: the reference point moves with the control process's endpoint speed limit
and is ramped, never stepped. ``ReferenceLimiter`` tracks a desired point with

    v_des = u * min(v_max, sqrt(a_max d), k d),   d = |p_des - p|, u = (p_des - p) / d
    v    <- v + clip(v_des - v, |Δv| <= a_max dt)
    p    <- p + v dt

so |v| <= v_max and |Δv| / dt <= a_max by construction, whatever the desired point does (a
jumping desired point is followed smoothly). sqrt(a_max d) leaves braking distance to stop
without overshoot; k d (the tracking gain) makes the approach linear near the point. The time
step is capped at ``max_step_s`` so a late cycle cannot move the reference far at once.

``RampLimiter`` does the same for a scalar (the stiffness scale): |Δk| <= dt / ramp_time_s.
Plain floats, no allocation per call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ReferenceLimits:
    """Limits of the reference point's motion and of the stiffness-scale ramp.

    Attributes:
        speed_m_per_s: maximum reference speed (the control process's endpoint speed limit).
        accel_m_per_s2: maximum reference acceleration.
        tracking_gain_per_s: k, the approach gain near the desired point (1/s).
        max_step_s: cap on the time step used per call (a late cycle moves at most this much).
        k_ramp_time_s: time a change of the stiffness scale by 1 (0 -> 1) takes.
    """

    speed_m_per_s: float = 0.25
    accel_m_per_s2: float = 1.0
    tracking_gain_per_s: float = 20.0
    max_step_s: float = 0.05
    k_ramp_time_s: float = 1.0

    def __post_init__(self) -> None:
        for name in (
            "speed_m_per_s",
            "accel_m_per_s2",
            "tracking_gain_per_s",
            "max_step_s",
            "k_ramp_time_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"{name} must be finite and positive, got {v}")


class ReferenceLimiter:
    """The limited reference point (state: position and velocity), module docstring."""

    __slots__ = ("_a", "_k", "_max_dt", "_v", "vx", "vy", "x", "y")

    def __init__(self, limits: ReferenceLimits, x_m: float, y_m: float) -> None:
        self._v = limits.speed_m_per_s
        self._a = limits.accel_m_per_s2
        self._k = limits.tracking_gain_per_s
        self._max_dt = limits.max_step_s
        self.x, self.y = x_m, y_m
        self.vx = self.vy = 0.0

    def step(self, x_des_m: float, y_des_m: float, dt_s: float) -> tuple[float, float]:
        """Advance by dt toward the desired point; returns the new reference position, m."""
        dt = min(max(dt_s, 0.0), self._max_dt)
        if dt == 0.0:
            return self.x, self.y
        ex, ey = x_des_m - self.x, y_des_m - self.y
        d = math.hypot(ex, ey)
        if d > 0.0:
            speed = min(self._v, math.sqrt(self._a * d), self._k * d)
            wx, wy = ex / d * speed, ey / d * speed
        else:
            wx = wy = 0.0
        dvx, dvy = wx - self.vx, wy - self.vy
        dv = math.hypot(dvx, dvy)
        dv_max = self._a * dt
        if dv > dv_max:
            dvx, dvy = dvx * dv_max / dv, dvy * dv_max / dv
        self.vx += dvx
        self.vy += dvy
        v = math.hypot(self.vx, self.vy)
        if v > self._v:  # only by rounding: |w| <= v_max and the step is a convex combination
            self.vx, self.vy = self.vx * self._v / v, self.vy * self._v / v
        self.x += self.vx * dt
        self.y += self.vy * dt
        return self.x, self.y


class RampLimiter:
    """A scalar moving toward its target by at most dt / ramp_time_s per call (rule 5)."""

    __slots__ = ("_max_dt", "_rate", "value")

    def __init__(self, limits: ReferenceLimits, value: float) -> None:
        self._rate = 1.0 / limits.k_ramp_time_s
        self._max_dt = limits.max_step_s
        self.value = value

    def step(self, target: float, dt_s: float) -> float:
        step = self._rate * min(max(dt_s, 0.0), self._max_dt)
        self.value += min(max(target - self.value, -step), step)
        return self.value
