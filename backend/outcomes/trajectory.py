"""A recorded endpoint trajectory and its speed (layer: backend outcomes, pure numpy).

Frame: the arm's base frame (x, y in metres), the frame of the control process's black box.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Relative spread of the sample intervals under which a recording counts as uniformly sampled.
UNIFORM_SAMPLING_TOLERANCE = 1e-3

#: An interval over this many median intervals is a gap (lost samples, a pause): the time-grid
#: low-pass treats the stretches on either side as separate recordings.
_GAP_FACTOR = 10.0


def _gaussian(p: FloatArray, sigma_samples: float) -> FloatArray:
    """Positions (n, 2) filtered by a Gaussian of ``sigma_samples`` (kernel ±4σ, odd
    reflection at both ends); returned as they are when the kernel would be one sample."""
    half = int(np.ceil(4.0 * sigma_samples))
    if half < 1:
        return p
    k = np.arange(-half, half + 1, dtype=np.float64)
    kernel = np.exp(-0.5 * (k / sigma_samples) ** 2)
    kernel /= kernel.sum()
    padded = np.pad(p, ((half, half), (0, 0)), mode="reflect", reflect_type="odd")
    return np.column_stack([np.convolve(padded[:, j], kernel, mode="valid") for j in range(2)])


@dataclass(frozen=True, slots=True, eq=False)
class EndpointTrajectory:
    """An endpoint recording, as the control process's black box stores it.

    Attributes:
        t_s: monotonic sample times, shape (n,), strictly increasing, seconds.
        p_m: endpoint position in the base frame, shape (n, 2), metres.
        force_n: interaction force measured at the endpoint, shape (n, 2), newtons; or None.
        assisted: per-sample flag "the reference was leading the patient" (the exercise
            runner's ``ReferenceCommand.assisted``), shape (n,); or None.
    """

    t_s: FloatArray
    p_m: FloatArray
    force_n: FloatArray | None = None
    assisted: BoolArray | None = None

    def __post_init__(self) -> None:
        n = self.t_s.shape[0] if self.t_s.ndim == 1 else -1
        if n < 2:
            raise ValueError("t_s must be 1-D with at least 2 samples")
        if self.p_m.shape != (n, 2):
            raise ValueError(f"p_m must have shape ({n}, 2), got {self.p_m.shape}")
        if self.force_n is not None and self.force_n.shape != (n, 2):
            raise ValueError(f"force_n must have shape ({n}, 2), got {self.force_n.shape}")
        if self.assisted is not None and self.assisted.shape != (n,):
            raise ValueError(f"assisted must have shape ({n},), got {self.assisted.shape}")
        arrays = [self.t_s, self.p_m] + ([] if self.force_n is None else [self.force_n])
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise ValueError("trajectory contains NaN or infinite values")
        if not np.all(np.diff(self.t_s) > 0.0):
            raise ValueError("t_s must be strictly increasing")

    @classmethod
    def from_arrays(
        cls,
        t_s: ArrayLike,
        p_m: ArrayLike,
        *,
        force_n: ArrayLike | None = None,
        assisted: ArrayLike | None = None,
    ) -> EndpointTrajectory:
        """Build from array-likes (copied to float64 / bool arrays)."""
        return cls(
            t_s=np.array(t_s, dtype=np.float64),
            p_m=np.array(p_m, dtype=np.float64),
            force_n=None if force_n is None else np.array(force_n, dtype=np.float64),
            assisted=None if assisted is None else np.array(assisted, dtype=np.bool_),
        )

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t_s.shape[0])

    def lowpass(self, cutoff_hz: float, *, on_time_grid: bool = False) -> EndpointTrajectory:
        """The trajectory with its positions low-passed: a zero-phase Gaussian filter whose
        -3 dB frequency is ``cutoff_hz`` (σ = 0.1325 / cutoff_hz, kernel ±4σ, odd reflection at
        both ends so that a recording starting or ending in motion is not bent toward zero).
        Force and flags are kept as they are.

        ``on_time_grid=False`` (segmentation version 2) filters in samples of the median
        interval. That is right only for uniform sampling: around an uneven interval (a cycle
        that read the motors late, then one early) it averages positions of unevenly spaced
        times, and the speed differentiated from them shows a spurious spike. ``True``
        (version 3) filters on a uniform time grid: each stretch without a gap (no interval
        over ``_GAP_FACTOR`` × the median) is linearly interpolated onto a grid of the median
        interval, filtered, and interpolated back at the recorded times. A uniformly sampled
        recording without gaps gives exactly what version 2 gives.

        Why a low-pass at all: the encoder quantises the endpoint to ~0.1 mm, and
        differentiating that at 500 Hz gives speed noise of the order of the movement itself
        (dozens of false speed peaks).
        """
        if not (np.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError(f"cutoff_hz must be positive, got {cutoff_hz}")
        dt = np.diff(self.t_s)
        median_dt_s = float(np.median(dt))
        if not on_time_grid:
            p = _gaussian(self.p_m, 0.1325 / (cutoff_hz * median_dt_s))
            return EndpointTrajectory(self.t_s, p, self.force_n, self.assisted)
        p = self.p_m.copy()
        cuts = np.flatnonzero(dt > _GAP_FACTOR * median_dt_s) + 1
        for i0, i1 in zip(np.r_[0, cuts], np.r_[cuts, self.n], strict=True):
            if i1 - i0 < 2:
                continue
            t = self.t_s[i0:i1]
            span_s = float(t[-1] - t[0])
            n_grid = max(2, round(span_s / median_dt_s) + 1)
            step_s = span_s / (n_grid - 1)
            if np.all(np.abs(np.diff(t) - step_s) <= UNIFORM_SAMPLING_TOLERANCE * step_s):
                p[i0:i1] = _gaussian(self.p_m[i0:i1], 0.1325 / (cutoff_hz * median_dt_s))
                continue
            sigma = 0.1325 / (cutoff_hz * step_s)
            grid_s = np.linspace(t[0], t[-1], n_grid)
            on_grid = np.column_stack([np.interp(grid_s, t, self.p_m[i0:i1, j]) for j in (0, 1)])
            smooth = _gaussian(on_grid, sigma)
            p[i0:i1] = np.column_stack([np.interp(t, grid_s, smooth[:, j]) for j in (0, 1)])
        return EndpointTrajectory(self.t_s, p, self.force_n, self.assisted)

    def speed_m_per_s(self) -> FloatArray:
        """Endpoint speed |dp/dt|, shape (n,), m/s (central differences, one-sided at the ends)."""
        v = np.gradient(self.p_m, self.t_s, axis=0)
        return np.hypot(v[:, 0], v[:, 1])


def uniform_speed(t_s: FloatArray, speed_m_per_s: FloatArray) -> tuple[FloatArray, float]:
    """The speed profile on a uniform grid and its sampling rate, for SPARC and LDLJ.

    Returned as is when the sample intervals agree within UNIFORM_SAMPLING_TOLERANCE (fs from the
    mean interval); otherwise linearly interpolated onto a grid with the median interval.
    """
    dt_s = np.diff(t_s)
    median_dt_s = float(np.median(dt_s))
    if float(np.max(np.abs(dt_s - median_dt_s))) <= UNIFORM_SAMPLING_TOLERANCE * median_dt_s:
        return speed_m_per_s, (t_s.shape[0] - 1) / float(t_s[-1] - t_s[0])
    n = int(np.floor((t_s[-1] - t_s[0]) / median_dt_s)) + 1
    grid_s = t_s[0] + median_dt_s * np.arange(n, dtype=np.float64)
    return np.interp(grid_s, t_s, speed_m_per_s), 1.0 / median_dt_s
