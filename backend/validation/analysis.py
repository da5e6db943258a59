"""Analysis of validation results (layer: backend validation, pure numpy).

Per test (the paper's Figs. 9-12): the force the rig applies to hold the endpoint, along the
tested axis, against the carriage position, averaged over the cycles for each stop and branch
(out / back); the experimental stiffness as the slope of a linear fit on the + side (s ≥ 0)
and on the − side (s ≤ 0) separately, each with its R²; the hysteresis as the area enclosed
between the out and the back branch on each side (J; positive when the loop dissipates).

Across tests (Figs. 13-14): experimental (+ side) against designated stiffness per pose and
axis, fitted with a quadratic k_exp = a k² + b k + c. :func:`fit_quadratic`'s standard errors
treat the fit's residuals as noise, which they are not on a simulated rig (there the residual
is the model's own higher-order curvature, and a t value of a/stderr measures nothing). The
report tests the curvature only against a stated noise model instead
(:func:`curvature_against_noise`): the F/T sensor's scatter within each stop's window, as
independent Gaussian noise on every sample, propagated into each slope; a run without sensor
noise is deterministic and gets no significance statistic.

Force sign (``backend.stiffness.target``): the force **the rig applies on the arm**, +K(p − p0)
for an ideal spring, so a positive slope is a stiffness. The F/T sensor measures the opposite
(the force the arm applies on the sensor); the runner converts once, when it samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.validation.protocol import BACK, OUT

__all__ = [
    "CurvatureTest",
    "LinearFit",
    "QuadraticFit",
    "TestAnalysis",
    "analyse_test",
    "curvature_against_noise",
    "fit_line",
    "fit_quadratic",
    "slope_noise_n_per_m",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LinearFit:
    """f = slope · s + intercept, least squares.

    Attributes:
        slope: N/m. intercept: N. r2: coefficient of determination. n: points used.
    """

    slope: float
    intercept: float
    r2: float
    n: int

    def to_json(self) -> dict[str, float | int]:
        """Plain JSON data."""
        return {"slope": self.slope, "intercept": self.intercept, "r2": self.r2, "n": self.n}


def fit_line(x: FloatArray, y: FloatArray) -> LinearFit:
    """Least-squares line through finite (x, y) pairs (NaN fit with fewer than two)."""
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    if x.size < 2 or np.ptp(x) == 0:
        return LinearFit(math.nan, math.nan, math.nan, int(x.size))
    slope, intercept = np.polyfit(x, y, 1)
    resid = y - (slope * x + intercept)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(resid**2)) / ss_tot if ss_tot > 0 else math.nan
    return LinearFit(float(slope), float(intercept), r2, int(x.size))


@dataclass(frozen=True, slots=True)
class QuadraticFit:
    """k_exp = a k² + b k + c over the designated stiffnesses, least squares.

    Attributes:
        coefficients: (a, b, c): a in (N/m)⁻¹, b dimensionless, c in N/m.
        stderr: standard errors of (a, b, c) (NaN with fewer than four points).
        r2: coefficient of determination.
        n: points used.
    """

    coefficients: tuple[float, float, float]
    stderr: tuple[float, float, float]
    r2: float
    n: int

    @property
    def t_quadratic(self) -> float:
        """a / stderr(a): how many standard errors the curvature is from zero."""
        a, se = self.coefficients[0], self.stderr[0]
        return a / se if se > 0 else (math.inf if a else math.nan)

    def curvature_share(self, k_max_n_per_m: float) -> float:
        """|a| k_max² / |k_exp(k_max)|: the quadratic term's share at the top stiffness."""
        a, b, c = self.coefficients
        top = a * k_max_n_per_m**2 + b * k_max_n_per_m + c
        return abs(a) * k_max_n_per_m**2 / abs(top) if top else math.nan

    def __call__(self, k_n_per_m: FloatArray) -> FloatArray:
        a, b, c = self.coefficients
        return a * k_n_per_m**2 + b * k_n_per_m + c

    def to_json(self) -> dict[str, Any]:
        """Plain JSON data."""
        return {
            "coefficients": list(self.coefficients),
            "stderr": list(self.stderr),
            "r2": self.r2,
            "n": self.n,
            "t_quadratic": self.t_quadratic,
        }


def fit_quadratic(k_designated: FloatArray, k_experimental: FloatArray) -> QuadraticFit:
    """Quadratic least squares with parameter standard errors (needs ≥ 3 finite points)."""
    ok = np.isfinite(k_designated) & np.isfinite(k_experimental)
    x, y = k_designated[ok], k_experimental[ok]
    nan3 = (math.nan, math.nan, math.nan)
    if x.size < 3:
        return QuadraticFit(nan3, nan3, math.nan, int(x.size))
    scale = float(np.max(np.abs(x)))  # condition the normal equations
    xs = x / scale
    design = np.stack((xs**2, xs, np.ones_like(xs)), axis=1)
    coef, *_ = np.linalg.lstsq(design, y, rcond=None)
    resid = y - design @ coef
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(resid @ resid) / ss_tot if ss_tot > 0 else math.nan
    unscale = np.array([1.0 / scale**2, 1.0 / scale, 1.0])
    if x.size > 3:
        s2 = float(resid @ resid) / (x.size - 3)
        cov = s2 * np.linalg.inv(design.T @ design)
        se = np.sqrt(np.maximum(np.diag(cov), 0.0)) * unscale
        stderr = (float(se[0]), float(se[1]), float(se[2]))
    else:
        stderr = nan3
    c = coef * unscale
    return QuadraticFit((float(c[0]), float(c[1]), float(c[2])), stderr, r2, int(x.size))


def slope_noise_n_per_m(
    s_m: FloatArray, force_std_n: FloatArray, *, samples_per_stop: int, cycles: int
) -> float:
    """Standard deviation of a side's slope under the sensor-noise model, N/m.

    Each stop averages ``samples_per_stop`` samples whose scatter ``force_std_n`` is the
    sensor's (independent, Gaussian); each fitted point averages ``cycles`` such stops. Then
    σ_slope = σ_point / sqrt(Σ (s − s̄)²) over the points of the side.

    Args:
        s_m: the fitted points' positions (one side, both branches), m.
        force_std_n: the within-window standard deviation of the stops, N.
        samples_per_stop / cycles: as run.
    """
    std = force_std_n[np.isfinite(force_std_n)]
    if s_m.size < 2 or std.size == 0:
        return math.nan
    sigma_point = float(np.sqrt(np.mean(std**2))) / math.sqrt(samples_per_stop * cycles)
    spread = float(np.sum((s_m - s_m.mean()) ** 2))
    return sigma_point / math.sqrt(spread) if spread > 0 else math.nan


@dataclass(frozen=True, slots=True)
class CurvatureTest:
    """The quadratic's curvature against the slopes' noise (weighted least squares).

    Attributes:
        a: the curvature, (N/m)⁻¹.
        a_stderr: its standard error under the noise model, (N/m)⁻¹ (NaN without noise).
        deterministic: no noise in the data: no significance statistic applies.
    """

    a: float
    a_stderr: float
    deterministic: bool

    @property
    def t(self) -> float:
        """a / stderr(a) under the noise model (NaN for a deterministic run)."""
        if self.deterministic or not self.a_stderr > 0:
            return math.nan
        return self.a / self.a_stderr


def curvature_against_noise(
    k_designated: FloatArray, k_experimental: FloatArray, slope_sigma_n_per_m: FloatArray
) -> CurvatureTest:
    """Weighted quadratic fit: a and its standard error from the slopes' own noise σ_i.

    σ_i = 0 everywhere (no sensor noise: a deterministic run) gives ``deterministic``.
    """
    ok = np.isfinite(k_designated) & np.isfinite(k_experimental)
    x, y, sig = k_designated[ok], k_experimental[ok], slope_sigma_n_per_m[ok]
    if x.size < 3:
        return CurvatureTest(math.nan, math.nan, False)
    if not np.any(np.isfinite(sig) & (sig > 0)):
        a = fit_quadratic(x, y).coefficients[0]
        return CurvatureTest(a, math.nan, True)
    sig = np.where(np.isfinite(sig) & (sig > 0), sig, np.nanmax(sig))
    scale = float(np.max(np.abs(x)))
    xs = x / scale
    design = np.stack((xs**2, xs, np.ones_like(xs)), axis=1) / sig[:, None]
    coef, *_ = np.linalg.lstsq(design, y / sig, rcond=None)
    cov = np.linalg.inv(design.T @ design)
    return CurvatureTest(float(coef[0]) / scale**2, float(math.sqrt(cov[0, 0])) / scale**2, False)


@dataclass(frozen=True, slots=True)
class TestAnalysis:
    """One test's force-displacement analysis.

    Attributes:
        s_m: the distinct stop positions, ascending, shape (m,), m.
        force_mean_n: force averaged over every stop at each position (all cycles, both
            branches), shape (m,), N.
        force_out_n: average over the cycles of the ``out`` stops (NaN where none), (m,), N.
        force_back_n: the same for ``back`` stops, (m,), N.
        force_std_n: standard deviation over the cycles, per (position, branch) pooled, (m,), N.
        plus: linear fit of the cycle-averaged points with s ≥ 0 (both branches).
        minus: the same for s ≤ 0.
        hysteresis_plus_j / hysteresis_minus_j: area between out and back on each side, J.
    """

    __test__ = False

    s_m: FloatArray
    force_mean_n: FloatArray
    force_out_n: FloatArray
    force_back_n: FloatArray
    force_std_n: FloatArray
    plus: LinearFit
    minus: LinearFit
    hysteresis_plus_j: float
    hysteresis_minus_j: float

    @property
    def hysteresis_j(self) -> float:
        """Total area of both loops, J (N·m)."""
        return self.hysteresis_plus_j + self.hysteresis_minus_j

    def to_json(self) -> dict[str, Any]:
        """Plain JSON data (NaN as null)."""
        return {
            "s_m": _list(self.s_m),
            "force_mean_n": _list(self.force_mean_n),
            "force_out_n": _list(self.force_out_n),
            "force_back_n": _list(self.force_back_n),
            "force_std_n": _list(self.force_std_n),
            "plus": self.plus.to_json(),
            "minus": self.minus.to_json(),
            "hysteresis_plus_j": self.hysteresis_plus_j,
            "hysteresis_minus_j": self.hysteresis_minus_j,
            "hysteresis_j": self.hysteresis_j,
        }


def _list(a: FloatArray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in a]


def _branch_mean(
    s_grid: FloatArray, s: FloatArray, f: FloatArray, mask: NDArray[np.bool_]
) -> FloatArray:
    out = np.full(s_grid.shape, np.nan)
    for i, sv in enumerate(s_grid):
        sel = mask & np.isclose(s, sv, atol=1e-9)
        if sel.any():
            out[i] = float(np.mean(f[sel]))
    return out


def _loop_area(s: FloatArray, out: FloatArray, back: FloatArray, side: int) -> float:
    """Enclosed area of one side's loop, J; the turning point and 0 close the branches."""
    sel = s * side >= -1e-12
    ss = s[sel]
    o, b = out[sel].copy(), back[sel].copy()
    turn = int(np.argmax(np.abs(ss)))
    zero = int(np.argmin(np.abs(ss)))
    if not np.isfinite(b[turn]):  # the turning stop is an out stop: both branches pass it
        b[turn] = o[turn]
    if not np.isfinite(o[zero]):  # each out leg starts from the stop at 0
        o[zero] = b[zero]
    ok = np.isfinite(o) & np.isfinite(b)
    if ok.sum() < 2:
        return math.nan
    order = np.argsort(ss[ok])
    x = ss[ok][order]
    diff = (o[ok] - b[ok])[order] * side  # out loads: above back on +, below it on −
    return float(np.sum(0.5 * (diff[1:] + diff[:-1]) * np.diff(x)))


def analyse_test(s_m: FloatArray, force_n: FloatArray, branch: NDArray[np.str_]) -> TestAnalysis:
    """Analyse one test from its per-stop averages.

    Args:
        s_m: carriage position of each stop, shape (n,), m.
        force_n: force the rig applies on the arm along the axis, per stop, (n,), N.
        branch: ``"out"`` / ``"back"`` per stop, (n,).
    """
    s = np.asarray(s_m, dtype=np.float64)
    f = np.asarray(force_n, dtype=np.float64)
    br = np.asarray(branch)
    grid = np.unique(np.round(s, 9))
    everything = np.ones(s.shape, dtype=bool)
    mean = _branch_mean(grid, s, f, everything)
    out = _branch_mean(grid, s, f, br == OUT)
    back = _branch_mean(grid, s, f, br == BACK)
    std = np.full(grid.shape, np.nan)
    for i, sv in enumerate(grid):
        devs = []
        for b in (OUT, BACK):
            sel = (br == b) & np.isclose(s, sv, atol=1e-9)
            if sel.sum() > 1:
                devs.extend(f[sel] - f[sel].mean())
        if devs:
            std[i] = float(np.sqrt(np.mean(np.square(devs))))
    # cycle-averaged points, one per (position, branch)
    pts_s = np.concatenate((grid, grid))
    pts_f = np.concatenate((out, back))
    plus = fit_line(pts_s[pts_s >= -1e-12], pts_f[pts_s >= -1e-12])
    minus = fit_line(pts_s[pts_s <= 1e-12], pts_f[pts_s <= 1e-12])
    return TestAnalysis(
        s_m=grid,
        force_mean_n=mean,
        force_out_n=out,
        force_back_n=back,
        force_std_n=std,
        plus=plus,
        minus=minus,
        hysteresis_plus_j=_loop_area(grid, out, back, +1),
        hysteresis_minus_j=_loop_area(grid, out, back, -1),
    )
