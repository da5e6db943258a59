"""Schemas of session notes, therapy plans and doses (layer: backend app edge).

Durations in seconds, counts as integers; a plan item's exercise is the ``POST
/api/sessions/{id}/exercise`` body without the simulator's virtual patient.
"""

from __future__ import annotations

import datetime as dt
import uuid
from typing import Annotated, Self

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from backend.app.schemas.exercises import ExerciseCreate, Kind, Mode, VirtualPatientIn

NoteText = Annotated[str, StringConstraints(max_length=4000)]
PlanName = Annotated[str, StringConstraints(strip_whitespace=True, min_length=1, max_length=100)]


class SessionNoteIn(BaseModel):
    """The therapist's note on a session; an empty text removes it."""

    model_config = ConfigDict(extra="forbid")

    text: NoteText


class SessionNoteOut(BaseModel):
    session_id: uuid.UUID
    text: str
    updated_at: dt.datetime | None
    updated_by: str | None


class PlanItemIn(BaseModel):
    """One exercise of a plan and its dose per session: ``blocks`` runs of it."""

    model_config = ConfigDict(extra="forbid")

    exercise: ExerciseCreate
    blocks: Annotated[int, Field(strict=True, ge=1, le=20)] = 1

    @model_validator(mode="after")
    def _no_virtual_patient(self) -> Self:
        if self.exercise.virtual_patient is not None:
            raise ValueError(
                "a plan holds no virtual patient (the simulator's is chosen when a block starts)"
            )
        return self


class PlanIn(BaseModel):
    """A named therapy plan: its exercises in order, each with its dose per session."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "Reaching, week 1",
                    "items": [
                        {
                            "exercise": {
                                "kind": "reach",
                                "mode": "assist_as_needed",
                                "n_targets": 5,
                                "distance_m": 0.06,
                                "repetitions": 1,
                            },
                            "blocks": 3,
                        }
                    ],
                }
            ]
        },
    )

    name: PlanName
    items: Annotated[list[PlanItemIn], Field(min_length=1, max_length=30)]


class PlanItemOut(BaseModel):
    index: int
    exercise: ExerciseCreate
    blocks: int
    description: str


class PlanOut(BaseModel):
    id: uuid.UUID
    patient_id: uuid.UUID
    name: str
    version: int
    archived: bool
    items: list[PlanItemOut]
    created_by: str | None
    created_at: dt.datetime
    updated_at: dt.datetime


class PlanItemProgress(BaseModel):
    index: int
    description: str
    blocks: int
    done_in_session: int = Field(description="blocks of this item completed in this session")
    done_overall: int = Field(description="blocks of this item completed in all sessions")
    running: bool = Field(description="a block of this item is running now")


class PlanProgressOut(BaseModel):
    """Progress through a plan in one session (a block is done when its run ended with all
    its trials ended, or, free exploration, after its whole duration)."""

    plan: PlanOut
    items: list[PlanItemProgress]
    next_item: int | None = Field(description="the first item with blocks left in this session")
    sessions_completed: int = Field(description="sessions in which every block was done")


class PlanNextIn(BaseModel):
    """Start the next block of a plan (or the block of ``item``) in the running session."""

    model_config = ConfigDict(extra="forbid")

    plan_id: uuid.UUID
    item: Annotated[int, Field(strict=True, ge=0, le=29)] | None = None
    virtual_patient: VirtualPatientIn | None = None


class DoseOut(BaseModel):
    """A dose: counts and seconds."""

    runs: int
    repetitions: int
    exercise_time_s: float
    active_time_s: float = Field(description="hand moving (speed at or above the threshold)")
    assisted_time_s: float = Field(description="the robot's reference leading the hand")


class KindDoseOut(DoseOut):
    kind: Kind


class RunDoseOut(DoseOut):
    run_id: uuid.UUID
    kind: Kind
    mode: Mode
    plan_id: uuid.UUID | None
    plan_version: int | None
    plan_item: int | None


class SessionDoseOut(BaseModel):
    session_id: uuid.UUID
    total: DoseOut
    by_kind: list[KindDoseOut]
    runs: list[RunDoseOut]
    cached: bool
    dose_version: str
    method: str
    moving_speed_m_per_s: float


class SessionDoseRow(BaseModel):
    session_id: uuid.UUID
    started_at: dt.datetime
    state: str
    total: DoseOut
    by_kind: list[KindDoseOut]


class WeekDoseOut(DoseOut):
    week_start: dt.date = Field(description="the week's Monday (ISO week, UTC)")
    sessions: int


class PatientDoseOut(BaseModel):
    """A patient's dose over ended sessions in a date range (inclusive, UTC days)."""

    patient_id: uuid.UUID
    date_from: dt.date | None
    date_to: dt.date | None
    total: DoseOut
    by_kind: list[KindDoseOut]
    by_week: list[WeekDoseOut]
    sessions: list[SessionDoseRow]
    dose_version: str
    method: str
    moving_speed_m_per_s: float


class WorkspaceOut(BaseModel):
    """A version of the patient's workspace, recorded by hand (base frame, metres)."""

    patient_id: uuid.UUID
    version: int
    polygon_m: list[list[float]] = Field(
        description="the region's corners [x, y], counter-clockwise (the hand positions' hull)"
    )
    area_m2: float
    samples: int = Field(description="how many recorded hand positions it was made of")
    session_id: uuid.UUID | None
    created_at: dt.datetime
    created_by: str | None


class WorkspaceRecordingOut(BaseModel):
    """A workspace recording in progress."""

    session_id: uuid.UUID
    recording: bool
