"""Planar geometry for outcome measures: hull, area, polyline distance (layer: backend outcomes).

Pure numpy; all points in the base frame, metres.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: m² to cm² (1 m² = 10,000 cm²).
CM2_PER_M2 = 1.0e4


def convex_hull_m(points_m: ArrayLike) -> FloatArray:
    """Convex hull vertices of planar points, counter-clockwise, shape (h, 2), metres.

    Andrew's monotone chain; collinear points on the hull's edges are dropped. Fewer than three
    distinct non-collinear points give a degenerate hull (h < 3) of zero area.
    """
    p = np.unique(np.asarray(points_m, dtype=np.float64).reshape(-1, 2), axis=0)
    if p.shape[0] < 3:
        return p
    pts = [(float(x), float(y)) for x, y in p]  # np.unique sorts lexicographically

    def chain(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for q in seq:
            while len(out) >= 2:
                (ox, oy), (ax, ay) = out[-2], out[-1]
                if (ax - ox) * (q[1] - oy) - (ay - oy) * (q[0] - ox) > 0.0:
                    break
                out.pop()
            out.append(q)
        return out

    lower = chain(pts)
    upper = chain(pts[::-1])
    return np.array(lower[:-1] + upper[:-1], dtype=np.float64).reshape(-1, 2)


def polygon_area_m2(vertices_m: ArrayLike) -> float:
    """Area of a simple polygon by the shoelace formula, m² (absolute value; 0 if < 3 vertices)."""
    v = np.asarray(vertices_m, dtype=np.float64).reshape(-1, 2)
    if v.shape[0] < 3:
        return 0.0
    x, y = v[:, 0], v[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


def workspace_area_m2(p_m: ArrayLike) -> float:
    """Workspace area: the area of the convex hull of endpoint positions (n, 2), m²."""
    return polygon_area_m2(convex_hull_m(p_m))


def area_m2_to_cm2(area_m2: float) -> float:
    """m² to cm², for display and export only (the UI / CSV / FHIR edge)."""
    return area_m2 * CM2_PER_M2


def path_length_m(p_m: FloatArray) -> float:
    """Length of the polyline through the points (n, 2), metres."""
    d = np.diff(p_m, axis=0)
    return float(np.sum(np.hypot(d[:, 0], d[:, 1])))


def distance_to_polyline_m(p_m: ArrayLike, polyline_m: ArrayLike) -> FloatArray:
    """Shortest distance of each point (n, 2) to a polyline (m >= 1 vertices, (m, 2)), (n,) m."""
    p = np.asarray(p_m, dtype=np.float64).reshape(-1, 2)
    poly = np.asarray(polyline_m, dtype=np.float64).reshape(-1, 2)
    if poly.shape[0] == 1:
        return np.hypot(*(p - poly[0]).T)
    a = poly[:-1]  # (m-1, 2) segment starts
    ab = poly[1:] - a
    ab_sq = np.einsum("ij,ij->i", ab, ab)
    ap = p[:, None, :] - a[None, :, :]  # (n, m-1, 2)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(ab_sq > 0.0, np.einsum("nij,ij->ni", ap, ab) / ab_sq, 0.0)
    u = np.clip(u, 0.0, 1.0)
    closest = a[None, :, :] + u[:, :, None] * ab[None, :, :]
    d = p[:, None, :] - closest
    return np.min(np.hypot(d[..., 0], d[..., 1]), axis=1)
