"""Hand-made trajectories for outcome-measure tests (minimum-jerk reaches, rests, lines)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
FS_HZ = 100.0


def minimum_jerk_s(tau: FloatArray) -> FloatArray:
    """Normalised minimum-jerk position 10τ³ - 15τ⁴ + 6τ⁵ for τ in [0, 1]."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def reach(
    p0_m: FloatArray,
    p1_m: FloatArray,
    *,
    t_start_s: float,
    duration_s: float,
    t_total_s: float,
    fs_hz: float = FS_HZ,
) -> tuple[FloatArray, FloatArray]:
    """A rest - minimum-jerk reach - rest recording: t_s (n,), p_m (n, 2)."""
    t_s = np.arange(round(t_total_s * fs_hz)) / fs_hz
    s = minimum_jerk_s((t_s - t_start_s) / duration_s)
    p_m = p0_m + s[:, None] * (p1_m - p0_m)
    return t_s, p_m
