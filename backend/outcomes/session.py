"""Per-session outcome measures and their aggregates (layer: backend outcomes, pure numpy).

A session's value of a per-movement measure is its mean over the session's movements (finite
values only: LDLJ is +inf for a jerk-free profile, the path length ratio NaN for a movement that
returns to its start). Session-level measures: workspace area (convex hull of all endpoint
positions, m²), share of time assisted over the whole recording, number of movements.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from backend.outcomes.geometry import workspace_area_m2
from backend.outcomes.measures import (
    MEASURES_V1,
    MeasureParams,
    MovementMeasures,
    Trial,
    assisted_share,
    movement_measures,
    trial_measures,
)
from backend.outcomes.registry import PER_MOVEMENT, Measure
from backend.outcomes.segmentation import SEGMENTATION_V3, SegmentationParams, segment_movements
from backend.outcomes.trajectory import EndpointTrajectory


@dataclass(frozen=True, slots=True)
class Aggregate:
    """Mean, sample standard deviation (0 for n = 1), median and count of the finite values."""

    mean: float
    sd: float
    median: float
    n: int


def aggregate(values: Sequence[float | int | None]) -> Aggregate | None:
    """Aggregate of the finite values (None and non-finite values skipped); None if none left."""
    x = np.array([float(v) for v in values if v is not None and math.isfinite(v)])
    if x.shape[0] == 0:
        return None
    sd = float(np.std(x, ddof=1)) if x.shape[0] > 1 else 0.0
    return Aggregate(float(np.mean(x)), sd, float(np.median(x)), int(x.shape[0]))


@dataclass(frozen=True, slots=True)
class SessionMeasures:
    """All measures of one recorded session.

    Attributes:
        movements: per-movement measures, in time order.
        workspace_area_m2: convex-hull area of all endpoint positions, m².
        duration_s: recording duration, s.
        assisted_share: share of the recording's time assisted, or None without flags.
        segmentation_version / measures_version: the parameter versions used.
    """

    movements: tuple[MovementMeasures, ...]
    workspace_area_m2: float
    duration_s: float
    assisted_share: float | None
    segmentation_version: str
    measures_version: str

    def aggregate(self, measure: Measure) -> Aggregate | None:
        """Aggregate over movements of a per-movement measure (ValueError for session ones)."""
        if measure not in PER_MOVEMENT:
            raise ValueError(f"{measure} is a session-level measure")
        return aggregate([getattr(m, measure.value) for m in self.movements])

    def values(self) -> dict[Measure, float]:
        """One value per measure, SI (module docstring); measures without data are omitted."""
        out: dict[Measure, float] = {}
        for measure in PER_MOVEMENT:
            agg = self.aggregate(measure)
            if agg is not None:
                out[measure] = agg.mean
        if self.assisted_share is not None:
            out[Measure.ASSISTED_SHARE] = self.assisted_share
        out[Measure.WORKSPACE_AREA] = self.workspace_area_m2
        out[Measure.N_MOVEMENTS] = float(len(self.movements))
        return out


def session_measures(
    trajectory: EndpointTrajectory,
    trials: Sequence[Trial] | None = None,
    *,
    segmentation: SegmentationParams = SEGMENTATION_V3,
    params: MeasureParams = MEASURES_V1,
) -> SessionMeasures:
    """Measures of a session: per trial when ``trials`` are given (``trial_measures``), else
    per segmented movement (target-related measures then None). The positions are first
    low-passed when ``segmentation.position_cutoff_hz`` is set (versions 2 and 3; 3 is the
    default).
    """
    if segmentation.position_cutoff_hz is not None:
        trajectory = trajectory.lowpass(
            segmentation.position_cutoff_hz, on_time_grid=segmentation.lowpass_on_time_grid
        )
    if trials is not None:
        movements = trial_measures(trajectory, trials, segmentation=segmentation, params=params)
    else:
        movements = tuple(
            movement_measures(trajectory, m, segmentation=segmentation, params=params)
            for m in segment_movements(trajectory, segmentation)
            if m.i_offset - m.i_onset >= 2
        )
    return SessionMeasures(
        movements=movements,
        workspace_area_m2=workspace_area_m2(trajectory.p_m),
        duration_s=float(trajectory.t_s[-1] - trajectory.t_s[0]),
        assisted_share=(
            None
            if trajectory.assisted is None
            else assisted_share(trajectory.assisted, trajectory.t_s)
        ),
        segmentation_version=segmentation.version,
        measures_version=params.version,
    )
