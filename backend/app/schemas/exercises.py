"""Schemas of exercises, outcome measures and progress (layer: backend app edge).

Numbers are strict (a boolean or a string is not a distance; NaN and infinity are refused) and
bounded so that no request can ask for an absurd exercise. SI units in every name; the outcome
values are in the display units of ``backend.outcomes.MEASURE_INFO`` (the name says which).
"""

from __future__ import annotations

import datetime as dt
import uuid
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Kind = Literal["reach", "trace", "free_exploration"]
Mode = Literal["passive", "assist_as_needed", "active"]
Shape = Literal["line", "circle", "figure_eight"]


def _num(*, gt: float | None = None, ge: float | None = None, le: float) -> Any:
    return Field(strict=True, allow_inf_nan=False, gt=gt, ge=ge, le=le)


def _int(*, ge: int, le: int) -> Any:
    return Field(strict=True, ge=ge, le=le)


Coordinate = Annotated[float, _num(ge=-2.0, le=2.0)]
Share = Annotated[float, _num(ge=0.0, le=1.0)]


class AssistanceIn(BaseModel):
    """The assist-as-needed rule (``backend.exercises.Prescription``); scales 0..1 of the
    prescribed stiffness, never above it."""

    model_config = ConfigDict(extra="forbid")

    k_scale_max: Annotated[float, _num(gt=0.0, le=1.0)] = 1.0
    k_scale_min: Share = 0.2
    k_scale_initial: Share | None = Field(default=None, description="null: k_scale_max")
    k_step_down: Share = Field(default=0.1, description="change after a successful trial")
    k_step_up: Share = Field(default=0.1, description="change after a failed trial")
    lag_tolerance_m: Annotated[float, _num(ge=0.0, le=0.2)] = Field(
        default=0.02, description="how far behind the schedule before the reference leads, m"
    )
    success_assisted_share: Share = Field(
        default=0.2, description="highest assisted share of a successful trial"
    )
    reach_tolerance_m: Annotated[float, _num(gt=0.0, le=0.1)] = Field(
        default=0.01, description="progress within this of a leg's end counts as reaching it, m"
    )


class VirtualPatientIn(BaseModel):
    """Simulated arm only: a virtual patient performs the exercise (seeded, reproducible)."""

    model_config = ConfigDict(extra="forbid")

    weakness: Share = Field(default=0.5, description="0 healthy, 1 no voluntary force")
    reaction_time_s: Annotated[float, _num(ge=0.0, le=5.0)] = 0.25
    mean_speed_m_per_s: Annotated[float, _num(gt=0.0, le=1.0)] = 0.1
    noise_force_n: Annotated[float, _num(ge=0.0, le=20.0)] = 0.0
    seed: Annotated[int, _int(ge=0, le=2**31 - 1)] = 0


class ExerciseCreate(BaseModel):
    """An exercise to run on the session's active prescription (SI, base frame).

    ``reach``: centre-out to ``n_targets`` targets ``distance_m`` around ``centre_m``;
    ``trace``: a ``path`` of size ``size_m`` centred on ``centre_m`` at ``speed_m_per_s``,
    ``laps`` times; ``free_exploration``: ``duration_s`` of free movement. ``centre_m`` null:
    the endpoint of the active prescription's reference pose.
    """

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "kind": "reach",
                    "mode": "assist_as_needed",
                    "centre_m": None,
                    "n_targets": 4,
                    "distance_m": 0.06,
                    "repetitions": 1,
                    "virtual_patient": {"weakness": 0.5, "seed": 1},
                }
            ]
        },
    )

    kind: Kind
    mode: Mode
    centre_m: (
        Annotated[list[Coordinate], Field(min_length=2, max_length=2, description="(x, y), m")]
        | None
    ) = None
    n_targets: Annotated[int, _int(ge=1, le=32)] = 8
    distance_m: Annotated[float, _num(gt=0.0, le=0.3)] = 0.08
    movement_time_s: Annotated[float, _num(gt=0.0, le=30.0)] = 1.5
    hold_s: Annotated[float, _num(ge=0.0, le=30.0)] = 0.5
    rest_s: Annotated[float, _num(ge=0.0, le=30.0)] = 1.0
    repetitions: Annotated[int, _int(ge=1, le=50)] = 1
    path: Shape = "circle"
    size_m: Annotated[float, _num(gt=0.0, le=0.3)] = 0.06
    speed_m_per_s: Annotated[float, _num(gt=0.0, le=0.5)] = 0.05
    laps: Annotated[int, _int(ge=1, le=50)] = 1
    duration_s: Annotated[float, _num(gt=0.0, le=3600.0)] = 60.0
    lead_in_s: Annotated[float, _num(ge=0.0, le=30.0)] = 2.0
    assistance: AssistanceIn = AssistanceIn()
    virtual_patient: VirtualPatientIn | None = None


class ExerciseGeometryOut(BaseModel):
    """What to draw, metres, base frame."""

    targets_m: list[list[float]]
    paths_m: list[list[list[float]]]
    n_trials: int
    duration_s: float


class ExerciseStatusOut(BaseModel):
    """The running exercise as of the latest control cycle (SI, base frame)."""

    kind: Kind
    mode: Mode
    elapsed_s: float
    duration_s: float
    p_ref_m: list[float] | None
    p_cue_m: list[float] | None
    k_scale: float | None
    assistance_k_scale: float | None
    mean_k_scale: float | None
    assisted: bool
    trial_index: int | None
    n_trials: int
    trials_ended: int
    trials_succeeded: int
    finished: bool
    virtual_patient: bool


class ExerciseOut(BaseModel):
    """One exercise run of a session: as started (SI) and how it ended."""

    id: uuid.UUID
    session_id: uuid.UUID
    spec: dict[str, Any] = Field(description="the exercise as run (ExerciseSpec fields, SI)")
    geometry: ExerciseGeometryOut
    virtual_patient: dict[str, Any] | None
    started_by: str | None = Field(description="user name of the therapist who started it")
    started_at: dt.datetime
    ended_at: dt.datetime | None
    end_reason: str | None
    mean_k_scale: float | None = Field(description="time-mean stiffness scale (when ended)")
    trials_ended: int
    trials_succeeded: int
    status: ExerciseStatusOut | None = Field(description="live status while it runs, else null")


class MeasureValueOut(BaseModel):
    """One session measure in display units."""

    measure: str = Field(description="the measure's export name (unit in the name)")
    label: str
    value: float | None
    unit: str = Field(description="UCUM code of the unit")


class SessionMeasuresOut(BaseModel):
    """A session's outcome measures (display units; null where undefined)."""

    session_id: uuid.UUID
    computed_at: dt.datetime
    segmentation_version: str
    measures_version: str
    values: list[MeasureValueOut]
    movements: list[dict[str, Any]] = Field(
        description="per movement: trial_index, t_onset_s, t_offset_s and every measure by its "
        "export name"
    )
    mean_k_scale: float | None = Field(description="time-mean stiffness scale during exercises")
    assisted_share: float | None = Field(description="share of exercise time assisted")
    cached: bool = Field(description="read from the stored measures of an ended session")


class ProgressSessionOut(BaseModel):
    session_id: uuid.UUID
    started_at: dt.datetime | None
    values: dict[str, float] = Field(description="export name → value in display units")
    mean_k_scale: float | None
    assisted_share: float | None
    exercise_kinds: list[str] = Field(default_factory=list, description="each kind once")
    exercise_modes: list[str] = Field(default_factory=list, description="each mode once")


class ExcludedSessionOut(BaseModel):
    """A session the progress view left out, and why ("aborted", "only 2 movements")."""

    session_id: uuid.UUID
    started_at: dt.datetime | None
    reason: str


class ProgressFiltersOut(BaseModel):
    kind: str | None = None
    mode: str | None = None
    include_short: bool = False
    min_movements: int


class TrendOut(BaseModel):
    """A measure's trend over sessions with the assistance trends beside it."""

    measure: str
    label: str
    unit: str
    slope_per_session: float | None = Field(description="display units per session")
    slope_ci95_per_session: list[float] | None = Field(
        default=None, description="95 % confidence interval of the slope (from 3 sessions)"
    )
    trend_label: str = Field(
        default="too few sessions",
        description="improving, getting worse, no clear change, too few sessions or no "
        "better direction (by trend_method)",
    )
    n: int = Field(description="sessions with this measure")
    first: float | None
    last: float | None
    improving: bool | None
    assisted_share_slope_per_session: float | None
    mean_k_scale_slope_per_session: float | None
    gain_with_more_help: bool = Field(description="improving while assistance rose")


class ProgressOut(BaseModel):
    patient_id: uuid.UUID
    sessions: list[ProgressSessionOut]
    trends: list[TrendOut]
    trend_method: str = ""
    min_sessions_for_trend: int = 0
    excluded: list[ExcludedSessionOut] = Field(default_factory=list)
    filters: ProgressFiltersOut | None = None
