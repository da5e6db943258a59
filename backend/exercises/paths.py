"""Exercise paths as arc-length-parametrised polylines (layer: backend exercises, pure numpy).

A ``Path`` is sampled once at construction (all allocation happens there); the per-cycle
queries ``point_at`` and ``nearest`` work on precomputed arrays and return plain floats.
Points in the arm's base frame, metres; arc length s in metres from the path's start.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Default sampling of curved paths: one vertex per millimetre at most, at least 64 vertices.
_DEFAULT_SPACING_M = 1.0e-3


@dataclass(frozen=True, slots=True, eq=False)
class Path:
    """A polyline with its cumulative arc length.

    Attributes:
        name: what the path is ("line", "circle", "figure_eight", ...).
        points_m: vertices, shape (m, 2), m >= 2, metres, base frame.
        s_m: arc length at each vertex, shape (m,), s_m[0] = 0, strictly increasing.
    """

    name: str
    points_m: FloatArray
    s_m: FloatArray = field(init=False)
    _s_list: list[float] = field(init=False, repr=False)
    _xy: list[tuple[float, float]] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        p = self.points_m
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 2 or not np.all(np.isfinite(p)):
            raise ValueError("a path needs finite vertices of shape (m >= 2, 2)")
        seg = np.hypot(*np.diff(p, axis=0).T)
        if np.any(seg <= 0.0):
            raise ValueError("path vertices must be distinct in sequence")
        s = np.concatenate(([0.0], np.cumsum(seg)))
        p.setflags(write=False)
        s.setflags(write=False)
        object.__setattr__(self, "s_m", s)
        object.__setattr__(self, "_s_list", [float(x) for x in s])
        object.__setattr__(self, "_xy", [(float(x), float(y)) for x, y in p])

    @property
    def length_m(self) -> float:
        """Total arc length, metres."""
        return self._s_list[-1]

    @property
    def start_m(self) -> tuple[float, float]:
        return self._xy[0]

    @property
    def end_m(self) -> tuple[float, float]:
        return self._xy[-1]

    def point_at(self, s_m: float) -> tuple[float, float]:
        """The point at arc length s (clamped to [0, length]), metres."""
        s_list = self._s_list
        if s_m <= 0.0:
            return self._xy[0]
        if s_m >= s_list[-1]:
            return self._xy[-1]
        i = bisect_right(s_list, s_m) - 1
        (x0, y0), (x1, y1) = self._xy[i], self._xy[i + 1]
        u = (s_m - s_list[i]) / (s_list[i + 1] - s_list[i])
        return x0 + u * (x1 - x0), y0 + u * (y1 - y0)

    def points_at(self, s_m: ArrayLike) -> FloatArray:
        """Vectorised ``point_at``: arc lengths (n,) to points (n, 2)."""
        s = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, self.length_m)
        return np.stack(
            [
                np.interp(s, self.s_m, self.points_m[:, 0]),
                np.interp(s, self.s_m, self.points_m[:, 1]),
            ],
            axis=-1,
        )

    def nearest(
        self, x_m: float, y_m: float, *, s_lo_m: float = 0.0, s_hi_m: float = math.inf
    ) -> tuple[float, float]:
        """Arc length and distance of the path point nearest to (x, y), searched within
        [s_lo, s_hi] (a window around the last progress keeps a self-crossing path, like the
        figure eight, from jumping to the other branch). Returns (s_m, distance_m).
        """
        s_list = self._s_list
        lo = max(0, bisect_right(s_list, max(s_lo_m, 0.0)) - 1)
        hi = min(len(s_list) - 1, bisect_right(s_list, min(s_hi_m, s_list[-1])))
        hi = max(hi, lo + 1)
        a = self.points_m[lo:hi]
        ab = self.points_m[lo + 1 : hi + 1] - a
        ab_sq = ab[:, 0] ** 2 + ab[:, 1] ** 2
        u = ((x_m - a[:, 0]) * ab[:, 0] + (y_m - a[:, 1]) * ab[:, 1]) / ab_sq
        np.clip(u, 0.0, 1.0, out=u)
        dx = a[:, 0] + u * ab[:, 0] - x_m
        dy = a[:, 1] + u * ab[:, 1] - y_m
        d_sq = dx * dx + dy * dy
        k = int(np.argmin(d_sq))
        s = s_list[lo + k] + float(u[k]) * (s_list[lo + k + 1] - s_list[lo + k])
        return min(max(s, s_lo_m), s_hi_m, s_list[-1]), math.sqrt(float(d_sq[k]))


def _n_vertices(length_m: float, spacing_m: float) -> int:
    return max(64, math.ceil(length_m / spacing_m) + 1)


def polyline_path(points_m: ArrayLike, *, name: str = "polyline") -> Path:
    """A path through the given vertices (m, 2), metres."""
    return Path(name, np.array(points_m, dtype=np.float64).reshape(-1, 2))


def line_path(p0_m: ArrayLike, p1_m: ArrayLike) -> Path:
    """The straight segment p0 -> p1, metres."""
    return polyline_path(np.stack([np.asarray(p0_m, float), np.asarray(p1_m, float)]), name="line")


def circle_path(
    centre_m: ArrayLike,
    radius_m: float,
    *,
    start_angle_rad: float = 0.0,
    counter_clockwise: bool = True,
    spacing_m: float = _DEFAULT_SPACING_M,
) -> Path:
    """One lap of a circle, starting and ending at centre + r (cos a0, sin a0)."""
    if not (math.isfinite(radius_m) and radius_m > 0.0):
        raise ValueError("radius_m must be finite and positive")
    n = _n_vertices(2.0 * math.pi * radius_m, spacing_m)
    sign = 1.0 if counter_clockwise else -1.0
    th = start_angle_rad + sign * np.linspace(0.0, 2.0 * math.pi, n)
    c = np.asarray(centre_m, dtype=np.float64)
    return Path("circle", c + radius_m * np.stack([np.cos(th), np.sin(th)], axis=1))


def figure_eight_path(
    centre_m: ArrayLike, half_width_m: float, *, spacing_m: float = _DEFAULT_SPACING_M
) -> Path:
    """One lap of a figure eight (lemniscate of Gerono) through its centre.

    p(θ) = centre + (a sin θ, (a/2) sin 2θ), θ in [0, 2π]: width 2a, height a; it starts and
    ends at the centre and crosses itself there at θ = π.
    """
    if not (math.isfinite(half_width_m) and half_width_m > 0.0):
        raise ValueError("half_width_m must be finite and positive")
    a = half_width_m
    fine = np.linspace(0.0, 2.0 * math.pi, 4097)
    xy = np.stack([a * np.sin(fine), 0.5 * a * np.sin(2.0 * fine)], axis=1)
    length_m = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    th = np.linspace(0.0, 2.0 * math.pi, _n_vertices(length_m, spacing_m))
    c = np.asarray(centre_m, dtype=np.float64)
    return Path("figure_eight", c + np.stack([a * np.sin(th), 0.5 * a * np.sin(2.0 * th)], axis=1))
