"""Schemas of patients, prescriptions, sessions and the audit log (layer: backend app edge)."""

from __future__ import annotations

import datetime as dt
import uuid
from typing import Annotated, Any, Self

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from backend.app.db.models import AffectedSide, PrescriptionStatus, SessionState
from backend.app.schemas.clinic import PlanOut, SessionNoteOut
from backend.app.schemas.common import AnglePair, Positive
from backend.app.schemas.stiffness import MapRequest, MapResponse

Notes = Annotated[str, StringConstraints(max_length=4000)]


class PatientCaps(BaseModel):
    """Per-patient caps; each may only tighten the clinic's (None keeps the clinic value)."""

    model_config = ConfigDict(extra="forbid")

    k_max_n_per_m: Positive | None = Field(default=None, description="largest stiffness, N/m")
    force_max_n: Positive | None = Field(default=None, description="largest force, N")
    q_min_rad: AnglePair | None = Field(default=None, description="workspace: joint minima")
    q_max_rad: AnglePair | None = Field(default=None, description="workspace: joint maxima")

    @model_validator(mode="after")
    def _ordered(self) -> Self:
        lo, hi = self.q_min_rad, self.q_max_rad
        if (
            lo is not None
            and hi is not None
            and not all(a < b for a, b in zip(lo, hi, strict=True))
        ):
            raise ValueError("q_min_rad must be below q_max_rad for both joints")
        return self


class PatientCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "affected_side": "left",
                    "notes": "post-stroke, week 3",
                    "caps": {"k_max_n_per_m": 2000.0, "force_max_n": 40.0},
                }
            ]
        },
    )

    affected_side: AffectedSide
    notes: Notes = ""
    caps: PatientCaps = PatientCaps()
    retention_hold: Annotated[bool, Field(strict=True)] = False


class PatientUpdate(BaseModel):
    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"caps": {"force_max_n": 30.0}}]}
    )

    affected_side: AffectedSide | None = None
    notes: Notes | None = None
    caps: PatientCaps | None = None
    retention_hold: Annotated[bool, Field(strict=True)] | None = None


class PatientPublic(BaseModel):
    """A patient: random id and pseudonym code. ``notes`` is withheld from researchers."""

    id: uuid.UUID
    code: str
    affected_side: AffectedSide
    notes: str | None
    caps: PatientCaps
    retention_hold: bool
    created_at: dt.datetime
    updated_at: dt.datetime


class PrescriptionCreate(MapRequest):
    """A stiffness prescription (the mapper's request) and whether to activate it at once."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "q_rad": [0.5235987755982988, 0.5235987755982988],
                    "kx_n_per_m": 800.0,
                    "ky_n_per_m": 800.0,
                    "displacement_m": [0.0, 0.02],
                    "method": "hybrid",
                    "activate": True,
                }
            ]
        },
    )

    activate: Annotated[bool, Field(strict=True)] = False


class SessionPrescriptionCreate(MapRequest):
    """A new prescription for a session's patient (the mapper's request; it is always activated,
    so it must be feasible)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "q_rad": [0.5235987755982988, 0.5235987755982988],
                    "kx_n_per_m": 1200.0,
                    "ky_n_per_m": 600.0,
                    "displacement_m": [0.0, 0.02],
                    "method": "hybrid",
                }
            ]
        },
    )


class PrescriptionPublic(BaseModel):
    id: uuid.UUID
    patient_id: uuid.UUID
    version: int
    status: PrescriptionStatus
    feasible: bool
    request: dict[str, Any]
    result: MapResponse
    created_at: dt.datetime
    created_by: str | None = Field(
        default=None, description="user name of the therapist who saved this version"
    )


class SessionCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    prescription_id: uuid.UUID = Field(description="an active prescription of this patient")


class SessionPublic(BaseModel):
    id: uuid.UUID
    patient_id: uuid.UUID
    prescription_id: uuid.UUID
    state: SessionState
    interrupted: bool
    abort_reason: str | None
    holds_robot: bool
    lease_remaining_s: float | None
    recording_chunks: int
    recording_samples: int
    has_recording: bool = Field(
        description="whether any control cycle was recorded (CSV, plot, measures and FHIR need one)"
    )
    stop_reason: str | None = Field(
        default=None, description="why motion last stopped (an e-stop or a fault), in words"
    )
    stops: int = Field(default=0, description="how many times an e-stop or a fault stopped it")
    needs_calibration: bool = Field(
        default=False,
        description="stopped by a fault that may have moved the joints' zero: calibrate "
        "again before arming",
    )
    end_reason: str | None = Field(
        default=None, description="why the service ended a session nobody started"
    )
    created_at: dt.datetime
    started_at: dt.datetime | None
    ended_at: dt.datetime | None


class SessionEventPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    at: dt.datetime
    t_monotonic_s: float | None
    source: str
    kind: str
    message: str


class LeasePublic(BaseModel):
    lease_remaining_s: float


class ExternalForce(BaseModel):
    """Simulated arm only: the virtual patient's hand pushes the endpoint."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"f_n": [5.0, 0]}]})

    f_n: Annotated[
        list[Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-50, le=50)]],
        Field(min_length=2, max_length=2),
    ]


class RecordingMetadata(BaseModel):
    session: SessionPublic
    patient_code: str
    prescription: PrescriptionPublic
    limits: dict[str, Any]
    versions: dict[str, Any]
    events: list[SessionEventPublic]
    columns: list[str]
    codec: str


class AuditPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    at: dt.datetime
    actor_id: uuid.UUID | None
    actor: str
    action: str
    outcome: str
    patient_id: uuid.UUID | None
    target: str | None
    from_value: dict[str, Any] | None
    to_value: dict[str, Any] | None


class PatientExport(BaseModel):
    patient: PatientPublic
    prescriptions: list[PrescriptionPublic]
    sessions: list[SessionPublic]
    events: dict[str, list[SessionEventPublic]]
    plans: list[PlanOut] = Field(description="the patient's therapy plans, archived ones too")
    notes: list[SessionNoteOut] | None = Field(
        description="the therapist's notes on the sessions (null for a reader who may not "
        "read them: researchers never see free text)"
    )


class EStopGate(BaseModel):
    """Where this page may send its e-stop besides the service's route (issue 15)."""

    url: str | None = Field(
        description="the gate's e-stop URL when a proxy routes it; null: this host, `port`"
    )
    port: int = Field(description="the gate's port on the service's host")
    capability: str = Field(
        description="POST it as the text body: it stops the arm, and grants nothing else"
    )


class RobotStatus(BaseModel):
    available: bool
    simulated: bool
    active_session_id: uuid.UUID | None = Field(
        description="the session holding the robot, when it is one of yours (else null)"
    )
    robot_in_use: bool
    link_lengths_m: list[float] = Field(
        description="the arm's link 1 (shoulder to elbow) and link 2 (elbow to endpoint), m"
    )
    estop_gate: EStopGate | None = Field(
        default=None, description="the e-stop gate (null: not running in this installation)"
    )
