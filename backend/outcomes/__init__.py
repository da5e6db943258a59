"""Outcome measures and progress of therapy sessions (layer: backend outcomes, pure numpy).

From a recorded endpoint trajectory (the control process's black box: t_s, p_m, force_n,
assisted flags) to movements, per-movement and per-session measures, trends over sessions and
their CSV / FHIR R4 export. No I/O, no web and no control code.

Public surface::

    from backend.outcomes import (
        EndpointTrajectory, Trial, segment_movements, session_measures, SessionSummary,
        progress, sessions_csv, fhir_bundle, sparc, ldlj,
    )

    traj = EndpointTrajectory.from_arrays(t_s, p_m, force_n=f_n, assisted=flags)
    trials = [Trial(t_appeared_s=ev.t_s, p_target_m=ev.p_target_m) for ev in target_events]
    measures = session_measures(traj, trials)          # SessionMeasures
    summary = SessionSummary.from_measures(measures, session_id=..., patient_id=...,
                                           effective=start, mean_k_scale=k_mean)
    bundle = fhir_bundle(summary)                      # JSON-ready dict
"""

from backend.outcomes.geometry import (
    CM2_PER_M2,
    area_m2_to_cm2,
    convex_hull_m,
    distance_to_polyline_m,
    path_length_m,
    polygon_area_m2,
    workspace_area_m2,
)
from backend.outcomes.measures import (
    MEASURES_V1,
    MeasureParams,
    MovementMeasures,
    Trial,
    assisted_share,
    count_speed_peaks,
    initial_direction_error_rad,
    movement_measures,
    trial_measures,
)
from backend.outcomes.progress import (
    MIN_TREND_SESSIONS,
    TREND_METHOD,
    ProgressRow,
    SessionSummary,
    Trend,
    TrendLabel,
    fhir_bundle,
    linear_trend,
    observation,
    progress,
    progress_csv,
    sessions_csv,
    trend_label,
    values_from_bundle,
)
from backend.outcomes.registry import (
    LOCAL_CODE_SYSTEM,
    MEASURE_INFO,
    PER_MOVEMENT,
    UCUM_SYSTEM,
    Measure,
    MeasureInfo,
    from_edge,
    local_code,
    to_edge,
)
from backend.outcomes.segmentation import (
    SEGMENTATION_V1,
    SEGMENTATION_V2,
    SEGMENTATION_V3,
    Movement,
    SegmentationParams,
    movement_in_window,
    segment_movements,
)
from backend.outcomes.session import Aggregate, SessionMeasures, aggregate, session_measures
from backend.outcomes.smoothness import ldlj, sparc
from backend.outcomes.trajectory import EndpointTrajectory

__all__ = [
    "CM2_PER_M2",
    "LOCAL_CODE_SYSTEM",
    "MEASURES_V1",
    "MEASURE_INFO",
    "MIN_TREND_SESSIONS",
    "PER_MOVEMENT",
    "SEGMENTATION_V1",
    "SEGMENTATION_V2",
    "SEGMENTATION_V3",
    "TREND_METHOD",
    "UCUM_SYSTEM",
    "Aggregate",
    "EndpointTrajectory",
    "Measure",
    "MeasureInfo",
    "MeasureParams",
    "Movement",
    "MovementMeasures",
    "ProgressRow",
    "SegmentationParams",
    "SessionMeasures",
    "SessionSummary",
    "Trend",
    "TrendLabel",
    "Trial",
    "aggregate",
    "area_m2_to_cm2",
    "assisted_share",
    "convex_hull_m",
    "count_speed_peaks",
    "distance_to_polyline_m",
    "fhir_bundle",
    "from_edge",
    "initial_direction_error_rad",
    "ldlj",
    "linear_trend",
    "local_code",
    "movement_in_window",
    "movement_measures",
    "observation",
    "path_length_m",
    "polygon_area_m2",
    "progress",
    "progress_csv",
    "segment_movements",
    "session_measures",
    "sessions_csv",
    "sparc",
    "to_edge",
    "trend_label",
    "trial_measures",
    "values_from_bundle",
    "workspace_area_m2",
]
