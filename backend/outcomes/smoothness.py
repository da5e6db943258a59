"""Movement smoothness from a speed profile: SPARC and LDLJ (layer: backend outcomes, pure numpy).

Both follow the reference implementation of Balasubramanian, Melendez-Calderon, Roby-Brami and
Burdet, "On the analysis of movement smoothness", J NeuroEng Rehabil 12:112 (2015), and its
published test vector: the speed profile v = exp(-5 t^2), t = -1.00, -0.99, ..., 0.99 s
(200 samples at 100 Hz) gives SPARC = -1.41403 and LDLJ = -5.81636.

Both measures are dimensionless: they do not change when the speed profile is multiplied by a
constant (amplitude) and change only by discretisation when it is stretched in time.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def _speed_profile(speed_m_per_s: ArrayLike, fs_hz: float, minimum_samples: int) -> FloatArray:
    v = np.asarray(speed_m_per_s, dtype=np.float64)
    if v.ndim != 1 or v.shape[0] < minimum_samples:
        raise ValueError(f"speed must be a 1-D profile of at least {minimum_samples} samples")
    if not np.all(np.isfinite(v)):
        raise ValueError("speed contains NaN or infinite values")
    if not (math.isfinite(fs_hz) and fs_hz > 0.0):
        raise ValueError(f"fs_hz must be finite and positive, got {fs_hz}")
    if float(np.max(np.abs(v))) == 0.0:
        raise ValueError("speed profile is identically zero: smoothness is undefined")
    return v


def sparc(
    speed_m_per_s: ArrayLike,
    *,
    fs_hz: float,
    pad_level: int = 4,
    cutoff_hz: float = 10.0,
    amplitude_threshold: float = 0.05,
) -> float:
    """Spectral arc length (SPARC) of a uniformly sampled speed profile, dimensionless (<= 0).

    With N samples at fs:

    1. zero-pad to N_fft = 2^(ceil(log2 N) + pad_level) points; V(f_k) = |FFT(v, N_fft)|_k,
       f_k = k fs / N_fft, and normalise V_hat = V / max(V);
    2. keep f_k <= cutoff_hz; the adaptive cut-off then keeps the contiguous band from the
       first to the last of those bins with V_hat >= amplitude_threshold (as in the reference
       implementation: index range [first, last], bins in between are kept even if below);
    3. SPARC = -sum_k sqrt( (Δf_k / (f_c - f_0))^2 + (ΔV_hat_k)^2 ) over that band, f_0 and
       f_c its first and last frequency.

    Args:
        speed_m_per_s: speed profile, shape (N,), any unit (the measure is scale-free).
        fs_hz: sampling rate.
        pad_level: zero-padding exponent (4 in the reference).
        cutoff_hz: maximum cut-off frequency (10 Hz in the reference).
        amplitude_threshold: adaptive cut-off threshold on V_hat (0.05 in the reference).
    """
    v = _speed_profile(speed_m_per_s, fs_hz, 2)
    n_fft = int(2 ** (math.ceil(math.log2(v.shape[0])) + pad_level))
    f_hz = np.arange(n_fft, dtype=np.float64) * (fs_hz / n_fft)
    magnitude = np.abs(np.fft.fft(v, n_fft))
    magnitude = magnitude / np.max(magnitude)
    in_band = f_hz <= cutoff_hz
    f_sel = f_hz[in_band]
    m_sel = magnitude[in_band]
    above = np.flatnonzero(m_sel >= amplitude_threshold)
    f_sel = f_sel[above[0] : above[-1] + 1]
    m_sel = m_sel[above[0] : above[-1] + 1]
    if f_sel.shape[0] < 2:
        # The whole spectrum above threshold sits in one bin: a flat (perfectly smooth) arc.
        return 0.0
    df = np.diff(f_sel) / (f_sel[-1] - f_sel[0])
    dm = np.diff(m_sel)
    return -float(np.sum(np.sqrt(df**2 + dm**2)))


def ldlj(speed_m_per_s: ArrayLike, *, fs_hz: float) -> float:
    """Log dimensionless jerk (LDLJ) of a uniformly sampled speed profile, dimensionless.

    LDLJ = -ln( (T^3 / v_peak^2) ∫ (d²v/dt²)^2 dt ), discretised as in the reference
    implementation with N samples at fs, dt = 1/fs:

    * T = N dt (the number of samples times dt, not (N - 1) dt);
    * v_peak = max_i v_i;
    * d²v/dt² at i = 1..N-2: (v_{i+1} - 2 v_i + v_{i-1}) / dt^2 (the second difference);
    * ∫ (d²v/dt²)^2 dt = dt * sum_i (d²v/dt²)_i^2.

    A profile with zero second difference (constant or linear speed) has no jerk: the result is
    +inf (infinitely smooth by this measure); callers aggregating sessions skip it.

    Args:
        speed_m_per_s: speed profile, shape (N,), N >= 3, any unit (the measure is scale-free).
        fs_hz: sampling rate.
    """
    v = _speed_profile(speed_m_per_s, fs_hz, 3)
    dt_s = 1.0 / fs_hz
    duration_s = v.shape[0] * dt_s
    jerk = np.diff(v, 2) / dt_s**2
    v_peak = float(np.max(v))
    if v_peak <= 0.0:
        raise ValueError("speed profile has no positive peak")
    dimensionless_jerk = (duration_s**3 / v_peak**2) * float(np.sum(jerk**2)) * dt_s
    if dimensionless_jerk == 0.0:
        return math.inf
    return -math.log(dimensionless_jerk)
