"""Minimum-jerk point-to-point motion (layer: backend exercises, pure numpy).

Flash & Hogan (1985): p(t) = p0 + (p1 - p0) s(τ), τ = t / T clamped to [0, 1],
s(τ) = 10τ³ - 15τ⁴ + 6τ⁵. Peak speed 1.875 |p1 - p0| / T at τ = 1/2; peak acceleration
(10 / √3) |p1 - p0| / T² ≈ 5.7735 |p1 - p0| / T² at τ = 1/2 ∓ √3/6.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Peak speed of a minimum-jerk move, in units of distance / duration.
PEAK_SPEED_FACTOR = 1.875
#: Peak acceleration of a minimum-jerk move, in units of distance / duration².
PEAK_ACCEL_FACTOR = 10.0 / math.sqrt(3.0)


def minimum_jerk_fraction(tau: float) -> float:
    """s(τ) = 10τ³ - 15τ⁴ + 6τ⁵ with τ clamped to [0, 1] (scalar, for the control cycle)."""
    t = min(max(tau, 0.0), 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def minimum_jerk_trajectory_m(
    p0_m: ArrayLike, p1_m: ArrayLike, duration_s: float, t_s: ArrayLike
) -> FloatArray:
    """Minimum-jerk positions p0 -> p1 over duration_s at times t_s (n,), (n, 2) m."""
    if not (math.isfinite(duration_s) and duration_s > 0.0):
        raise ValueError("duration_s must be finite and positive")
    tau = np.clip(np.asarray(t_s, dtype=np.float64) / duration_s, 0.0, 1.0)
    s = tau**3 * (10.0 + tau * (-15.0 + 6.0 * tau))
    p0 = np.asarray(p0_m, dtype=np.float64)
    return p0 + s[..., None] * (np.asarray(p1_m, dtype=np.float64) - p0)
