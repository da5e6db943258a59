"""The patient's workspace recorded by hand: the region of the table their hand reached
(layer: backend app; issue 16, item 2).

The therapist guides the patient's hand around with the arm compliant; the hand positions the
control process recorded meanwhile become a polygon: their convex hull (shapely, GEOS). A hull,
not a tighter outline: the guided hand sweeps the region's inside unevenly, and a point between
two reached ones is taken as reachable; the hull is what clinicians call the "reach envelope".
Points of exercises and prescriptions are then checked against the latest version, and a point
outside is refused with how far outside it is, in cm (the therapist's unit at the table).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

__all__ = [
    "MIN_AREA_M2",
    "MIN_SAMPLES",
    "TOLERANCE_M",
    "Region",
    "WorkspaceRecordingError",
    "region_from_samples",
]

MIN_SAMPLES = 500
"""Fewer recorded positions than this (a second of recording at the control rate of 500 Hz,
one row per cycle) is not a workspace."""
MIN_AREA_M2 = 0.0025
"""Smaller than 50 cm²: the hand was not guided around (a 5 × 5 cm patch)."""
TOLERANCE_M = 0.005
"""A point within 5 mm of the outline counts as inside (the hand's own size and tremor)."""
_SIMPLIFY_M = 0.002


class WorkspaceRecordingError(ValueError):
    """The recorded positions do not make a workspace (the message says what to do)."""


def _cm(p_m: Sequence[float]) -> str:
    return f"({100.0 * p_m[0]:.1f}, {100.0 * p_m[1]:.1f}) cm"


@dataclass(frozen=True)
class Region:
    """A recorded workspace: a convex polygon in the base frame, metres."""

    polygon_m: tuple[tuple[float, float], ...]
    """Its corners, counter-clockwise, not closed (the last is not the first again)."""

    @classmethod
    def of(cls, polygon_m: Sequence[Sequence[float]]) -> Region:
        return cls(tuple((float(x), float(y)) for x, y in polygon_m))

    @property
    def _shape(self) -> shapely.Polygon:
        return shapely.Polygon(self.polygon_m)

    @property
    def area_m2(self) -> float:
        return float(self._shape.area)

    def outside_by_m(self, p_m: Sequence[float]) -> float:
        """How far ``p_m`` lies outside (0 inside or on the outline), metres."""
        return float(self._shape.distance(shapely.Point(float(p_m[0]), float(p_m[1]))))

    def contains(self, p_m: Sequence[float]) -> bool:
        return self.outside_by_m(p_m) <= TOLERANCE_M

    def refusal(self, what: str, p_m: Sequence[float]) -> str | None:
        """Why ``what`` at ``p_m`` cannot be placed (None: it is inside), in cm."""
        d_m = self.outside_by_m(p_m)
        if d_m <= TOLERANCE_M:
            return None
        return (
            f"{what} at {_cm(p_m)} lies {100.0 * d_m:.1f} cm outside the patient's recorded "
            "workspace: place it inside, or record the workspace again"
        )

    def first_refusal(self, what: str, points_m: NDArray[np.float64]) -> str | None:
        """The refusal of the point of ``points_m`` (N × 2) farthest outside, if any."""
        if points_m.size == 0:
            return None
        d = np.atleast_1d(np.asarray(shapely.distance(self._shape, shapely.points(points_m))))
        worst = int(np.argmax(d))
        return None if d[worst] <= TOLERANCE_M else self.refusal(what, points_m[worst])


def region_from_samples(p_m: NDArray[np.float64]) -> Region:
    """The workspace of recorded hand positions ``p_m`` (N × 2, metres; rows with a NaN are
    left out): their convex hull, slightly simplified.

    Raises:
        WorkspaceRecordingError: too few positions, or too small a region.
    """
    pts = np.asarray(p_m, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < MIN_SAMPLES:
        raise WorkspaceRecordingError(
            f"only {len(pts)} hand positions were recorded (at least {MIN_SAMPLES}): record "
            "for longer while guiding the hand around"
        )
    hull = shapely.MultiPoint(pts).convex_hull.simplify(_SIMPLIFY_M)
    if not isinstance(hull, shapely.Polygon) or hull.area < MIN_AREA_M2:
        area_cm2 = 0.0 if not isinstance(hull, shapely.Polygon) else hull.area * 1e4
        raise WorkspaceRecordingError(
            f"the hand covered only {area_cm2:.0f} cm² (at least {MIN_AREA_M2 * 1e4:.0f} cm²): "
            "guide it around the whole region the patient can reach"
        )
    ring = shapely.geometry.polygon.orient(hull, sign=1.0).exterior.coords[:-1]
    return Region.of(ring)
