"""Data of the live plots: force against displacement along the prescription's axis, and force
over time (layer: backend viewer, numpy; a small bounded ring buffer).
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from backend.viewer.state import ViewerState
from hardware.arm import ArmGeometry, forward_kinematics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Sample:
    """One plotted sample: time (s, monotonic), displacement along u (m), force (N)."""

    t_s: float
    s_m: float
    f_along_n: float
    fx_n: float
    fy_n: float


def axis_of(state: ViewerState) -> FloatArray:
    """Unit direction u of the prescription's axis (its predicted displacement), else +X."""
    if state.d_m is not None:
        norm = float(np.hypot(state.d_m[0], state.d_m[1]))
        if norm > 0.0:
            return np.asarray(state.d_m / norm, dtype=np.float64)
    return np.array([1.0, 0.0])


class PlotHistory:
    """The last ``window_s`` seconds of samples (at most ``max_samples``, drop-oldest)."""

    def __init__(self, *, window_s: float = 10.0, max_samples: int = 1_000) -> None:
        if not (window_s > 0.0 and max_samples > 1):
            raise ValueError("window_s must be positive and max_samples > 1")
        self.window_s = window_s
        self._samples: collections.deque[Sample] = collections.deque(maxlen=max_samples)
        self._last_t = -math.inf

    def add(self, geometry: ArmGeometry, state: ViewerState) -> None:
        """Record ``state`` (once per distinct sample time)."""
        if state.t_monotonic_s <= self._last_t:
            return
        self._last_t = state.t_monotonic_s
        u = axis_of(state)
        f = state.force_n
        if state.q0_rad is None:
            s = math.nan
        else:
            p = forward_kinematics(geometry, state.q_rad)
            s = float(u @ (p - forward_kinematics(geometry, state.q0_rad)))
        self._samples.append(Sample(state.t_monotonic_s, s, float(u @ f), float(f[0]), float(f[1])))
        while self._samples and self._samples[0].t_s < state.t_monotonic_s - self.window_s:
            self._samples.popleft()

    def clear(self) -> None:
        """Forget every sample (e.g. when the prescription's axis changes)."""
        self._samples.clear()

    def time_series(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(t relative to the newest sample in s, force along u, F_x, F_y in N); >= 2 samples."""
        if len(self._samples) < 2:
            z = np.array([-self.window_s, 0.0])
            return z, np.zeros(2), np.zeros(2), np.zeros(2)
        a = np.array([(s.t_s, s.f_along_n, s.fx_n, s.fy_n) for s in self._samples])
        return a[:, 0] - a[-1, 0], a[:, 1], a[:, 2], a[:, 3]

    def force_displacement(
        self, k_along_n_per_m: float | None
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(displacement along u in mm, ascending; ideal force u^T K u * s in N; live force in N).

        One point per recorded sample with a known displacement (uPlot needs an ascending x and
        no NaN); the ideal line is zero without a target. At least two points.
        """
        a = np.array([(s.s_m, s.f_along_n) for s in self._samples]).reshape(-1, 2)
        a = a[np.isfinite(a[:, 0])]
        if a.shape[0] < 2:
            a = np.array([[-0.03, 0.0], [0.03, 0.0]])
        a = a[np.argsort(a[:, 0], kind="stable")]
        k = 0.0 if k_along_n_per_m is None else k_along_n_per_m
        return a[:, 0] * 1e3, k * a[:, 0], a[:, 1]
