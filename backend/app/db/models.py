"""The ORM models (layer: backend app persistence; SQLAlchemy 2 typed declarative).

Clinical data carries random UUIDs and a pseudonym code only; nothing here re-identifies a
patient. Deleting a patient cascades to prescriptions, sessions, events, recording chunks,
exercise runs, session measures, doses and notes, and therapy plans; the audit log keeps only
ids (append-only, never payloads or secrets).
"""

from __future__ import annotations

import datetime as dt
import enum
import uuid
from typing import Any, ClassVar

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    UniqueConstraint,
    Uuid,
    false,
    func,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship
from sqlalchemy.types import TypeDecorator


def utcnow() -> dt.datetime:
    """Now, timezone-aware UTC."""
    return dt.datetime.now(dt.UTC)


class UTCDateTime(TypeDecorator[dt.datetime]):
    """A timezone-aware UTC datetime on every backend (SQLite stores it naive)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is not None and value.tzinfo is None:
            raise ValueError("naive datetime")
        return value

    def process_result_value(self, value: dt.datetime | None, dialect: Any) -> dt.datetime | None:
        if value is not None and value.tzinfo is None:
            return value.replace(tzinfo=dt.UTC)
        return value


class Base(DeclarativeBase):
    """Declarative base of every table."""

    type_annotation_map: ClassVar[dict[Any, Any]] = {
        dict[str, Any]: JSON,
        dt.datetime: UTCDateTime(),
    }


class Role(enum.StrEnum):
    """What a user may do (see README: roles)."""

    ADMIN = "admin"
    THERAPIST = "therapist"
    RESEARCHER = "researcher"


class AffectedSide(enum.StrEnum):
    """The patient's affected side."""

    LEFT = "left"
    RIGHT = "right"
    BOTH = "both"
    NONE = "none"


class PrescriptionStatus(enum.StrEnum):
    """A prescription version's status; only a feasible one can be active."""

    DRAFT = "draft"
    ACTIVE = "active"
    RETIRED = "retired"


class SessionState(enum.StrEnum):
    """The therapy session state machine (see backend.app.sessions)."""

    CREATED = "created"
    CALIBRATED = "calibrated"
    ARMED = "armed"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPED = "stopped"
    """Motion ended by an e-stop or a fault; the session still holds the robot and records:
    acknowledge, arm, resume (see backend.app.sessions.state.STOP_OR_ABORT)."""
    ENDED = "ended"
    ABORTED = "aborted"


def _enum(e: type[enum.StrEnum]) -> Enum:
    return Enum(e, native_enum=False, length=16, values_callable=lambda x: [m.value for m in x])


class User(Base):
    __tablename__ = "users"

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    username: Mapped[str] = mapped_column(String(64), unique=True)
    password_hash: Mapped[str] = mapped_column(String(256))
    role: Mapped[Role] = mapped_column(_enum(Role))
    active: Mapped[bool] = mapped_column(Boolean, default=True)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    password_change_required: Mapped[bool] = mapped_column(
        Boolean, default=False, server_default=false()
    )
    """The password was set by someone else (the first start's printed one, an admin's reset):
    until its owner chooses a new one, every request but the password change is refused."""


# One spelling per name: ``admin`` and ``ADMIN`` cannot both exist (log-in ignores case).
Index("ix_users_username_lower", func.lower(User.username), unique=True)


class AuthSession(Base):
    """A login: the access token's id (``jti``); revoking the row revokes the token."""

    __tablename__ = "auth_sessions"

    id: Mapped[str] = mapped_column(String(64), primary_key=True)
    user_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[dt.datetime]
    revoked: Mapped[bool] = mapped_column(Boolean, default=False)


class ApiToken(Base):
    """A long-lived token for scripts; only its SHA-256 is stored."""

    __tablename__ = "api_tokens"

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    user_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(100))
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    scopes: Mapped[str] = mapped_column(String(200))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    expires_at: Mapped[dt.datetime]
    revoked: Mapped[bool] = mapped_column(Boolean, default=False)


class Patient(Base):
    __tablename__ = "patients"

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    code: Mapped[str] = mapped_column(String(32), unique=True)
    therapist_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id"), index=True)
    affected_side: Mapped[AffectedSide] = mapped_column(_enum(AffectedSide))
    notes: Mapped[str] = mapped_column(Text, default="")
    k_max_n_per_m: Mapped[float | None] = mapped_column(Float)
    force_max_n: Mapped[float | None] = mapped_column(Float)
    q_min_rad: Mapped[list[float] | None] = mapped_column(JSON)
    q_max_rad: Mapped[list[float] | None] = mapped_column(JSON)
    retention_hold: Mapped[bool] = mapped_column(Boolean, default=False)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    prescriptions: Mapped[list[Prescription]] = relationship(
        back_populates="patient", cascade="all, delete-orphan", passive_deletes=True
    )
    sessions: Mapped[list[TherapySession]] = relationship(
        back_populates="patient", cascade="all, delete-orphan", passive_deletes=True
    )


class Prescription(Base):
    __tablename__ = "prescriptions"
    __table_args__ = (UniqueConstraint("patient_id", "version"),)

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    patient_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("patients.id", ondelete="CASCADE"), index=True
    )
    version: Mapped[int] = mapped_column(Integer)
    status: Mapped[PrescriptionStatus] = mapped_column(_enum(PrescriptionStatus))
    request: Mapped[dict[str, Any]] = mapped_column(JSON)
    result: Mapped[dict[str, Any]] = mapped_column(JSON)
    feasible: Mapped[bool] = mapped_column(Boolean)
    created_by: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id"))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)

    patient: Mapped[Patient] = relationship(back_populates="prescriptions")


class TherapySession(Base):
    __tablename__ = "therapy_sessions"

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    patient_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("patients.id", ondelete="CASCADE"), index=True
    )
    prescription_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("prescriptions.id", ondelete="CASCADE")
    )
    therapist_id: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id"))
    state: Mapped[SessionState] = mapped_column(_enum(SessionState), index=True)
    interrupted: Mapped[bool] = mapped_column(Boolean, default=False)
    abort_reason: Mapped[str | None] = mapped_column(String(500))
    stop_reason: Mapped[str | None] = mapped_column(String(500))
    """Why motion last stopped (the alarm in words); kept after the session resumed."""
    stops: Mapped[int] = mapped_column(Integer, default=0)
    """How many times an e-stop or a fault stopped the session."""
    needs_calibration: Mapped[bool] = mapped_column(Boolean, default=False)
    """The fault that stopped it may have moved the joints' zero: calibrate before arming."""
    end_reason: Mapped[str | None] = mapped_column(String(500))
    """Why the service ended a session nobody started (replaced, idle, restart)."""
    versions: Mapped[dict[str, Any]] = mapped_column(JSON)
    limits: Mapped[dict[str, Any]] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    started_at: Mapped[dt.datetime | None]
    ended_at: Mapped[dt.datetime | None]

    patient: Mapped[Patient] = relationship(back_populates="sessions")
    events: Mapped[list[SessionEvent]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True, order_by="SessionEvent.id"
    )


class SessionEvent(Base):
    """A session's transitions and the control process's safety events, in order."""

    __tablename__ = "session_events"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("therapy_sessions.id", ondelete="CASCADE"), index=True
    )
    at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    t_monotonic_s: Mapped[float | None] = mapped_column(Float)
    source: Mapped[str] = mapped_column(String(16))
    kind: Mapped[str] = mapped_column(String(40))
    message: Mapped[str] = mapped_column(String(1000))


class RecordingChunk(Base):
    """About one second of black-box rows, compressed (see backend.app.recording)."""

    __tablename__ = "recording_chunks"
    __table_args__ = (Index("ix_chunks_session_seq", "session_id", "seq", unique=True),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("therapy_sessions.id", ondelete="CASCADE")
    )
    seq: Mapped[int] = mapped_column(Integer)
    n_samples: Mapped[int] = mapped_column(Integer)
    first_cycle: Mapped[int] = mapped_column(Integer)
    t0_monotonic_s: Mapped[float] = mapped_column(Float)
    codec: Mapped[str] = mapped_column(String(40))
    data: Mapped[bytes] = mapped_column(LargeBinary)


class AuditEntry(Base):
    """Append-only: who, when, what, which patient, from → to, outcome."""

    __tablename__ = "audit_log"

    id: Mapped[int] = mapped_column(Integer, primary_key=True, autoincrement=True)
    at: Mapped[dt.datetime] = mapped_column(default=utcnow, index=True)
    actor_id: Mapped[uuid.UUID | None] = mapped_column(Uuid)
    actor: Mapped[str] = mapped_column(String(64))
    action: Mapped[str] = mapped_column(String(64))
    outcome: Mapped[str] = mapped_column(String(16))
    patient_id: Mapped[uuid.UUID | None] = mapped_column(Uuid, index=True)
    target: Mapped[str | None] = mapped_column(String(200))
    from_value: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    to_value: Mapped[dict[str, Any] | None] = mapped_column(JSON)


class ExerciseRun(Base):
    """One exercise run in a session: the spec and geometry as started (SI), and how it ended.

    ``spec`` is the :class:`backend.exercises.ExerciseSpec` as JSON, ``geometry`` the drawn
    targets and paths (``backend.exercises.exercise_geometry``), ``virtual_patient`` the
    simulated patient's parameters (or null). ``t_started_monotonic_s`` is the control
    process's clock when it was sent (the recording's time axis; rows of this run follow it).
    """

    __tablename__ = "exercises"

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("therapy_sessions.id", ondelete="CASCADE"), index=True
    )
    spec: Mapped[dict[str, Any]] = mapped_column(JSON)
    geometry: Mapped[dict[str, Any]] = mapped_column(JSON)
    virtual_patient: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    started_by: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id"))
    started_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    t_started_monotonic_s: Mapped[float] = mapped_column(Float)
    ended_at: Mapped[dt.datetime | None]
    end_reason: Mapped[str | None] = mapped_column(String(500))
    mean_k_scale: Mapped[float | None] = mapped_column(Float)
    trials_ended: Mapped[int] = mapped_column(Integer, default=0)
    trials_succeeded: Mapped[int] = mapped_column(Integer, default=0)
    plan_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("therapy_plans.id", ondelete="SET NULL")
    )
    """The therapy plan this run was started from ("next in plan"), or null."""
    plan_version: Mapped[int | None] = mapped_column(Integer)
    plan_item: Mapped[int | None] = mapped_column(Integer)
    """The plan's item (0-based) in the plan version the run was started from."""


class SessionOutcome(Base):
    """A session's outcome measures, computed from its recording once it has ended (SI).

    ``values`` maps ``backend.outcomes.Measure`` values (SI names) to SI values; ``movements``
    is one object per movement (``MovementMeasures`` fields, SI, null where undefined).
    """

    __tablename__ = "session_measures"

    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("therapy_sessions.id", ondelete="CASCADE"), primary_key=True
    )
    computed_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    segmentation_version: Mapped[str] = mapped_column(String(16))
    measures_version: Mapped[str] = mapped_column(String(16))
    values: Mapped[dict[str, Any]] = mapped_column(JSON)
    movements: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    mean_k_scale: Mapped[float | None] = mapped_column(Float)
    assisted_share: Mapped[float | None] = mapped_column(Float)


class SessionNote(Base):
    """The therapist's free-text note on a session (one per session, editable; audited as
    "changed", never with its text)."""

    __tablename__ = "session_notes"

    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("therapy_sessions.id", ondelete="CASCADE"), primary_key=True
    )
    text: Mapped[str] = mapped_column(Text)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_by: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id"))


class TherapyPlan(Base):
    """A patient's named therapy plan: an ordered list of exercises with their doses.

    ``items`` is a list of ``{"exercise": <ExerciseCreate without virtual patient>, "blocks":
    n}`` (SI); each edit bumps ``version`` (runs name the version they were started from, so
    progress never counts a run against an item that has changed). Plans are archived, never
    deleted, while runs refer to them.
    """

    __tablename__ = "therapy_plans"

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    patient_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("patients.id", ondelete="CASCADE"), index=True
    )
    name: Mapped[str] = mapped_column(String(100))
    version: Mapped[int] = mapped_column(Integer, default=1)
    items: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
    archived: Mapped[bool] = mapped_column(Boolean, default=False)
    created_by: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id"))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    updated_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class PatientWorkspace(Base):
    """The region of the table a patient's hand reached, recorded by hand (the therapist guides
    the hand around with the arm compliant): a polygon in the base frame (x, y metres), one
    version per recording; exercises and prescriptions are placed inside the latest one.

    ``polygon_m`` is the convex hull of the recorded hand positions, counter-clockwise, as a
    list of [x, y]; ``samples`` how many positions it was made of; ``session_id`` the session
    it was recorded in.
    """

    __tablename__ = "patient_workspaces"
    __table_args__ = (UniqueConstraint("patient_id", "version"),)

    id: Mapped[uuid.UUID] = mapped_column(Uuid, primary_key=True, default=uuid.uuid4)
    patient_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("patients.id", ondelete="CASCADE"), index=True
    )
    version: Mapped[int] = mapped_column(Integer)
    polygon_m: Mapped[list[list[float]]] = mapped_column(JSON)
    samples: Mapped[int] = mapped_column(Integer)
    session_id: Mapped[uuid.UUID | None] = mapped_column(
        ForeignKey("therapy_sessions.id", ondelete="SET NULL")
    )
    created_by: Mapped[uuid.UUID] = mapped_column(ForeignKey("users.id"))
    created_at: Mapped[dt.datetime] = mapped_column(default=utcnow)


class SessionDose(Base):
    """A session's dose (repetitions, exercise, moving and assisted time per exercise run),
    computed from its recording once it has ended (SI; ``backend.outcomes.dose``)."""

    __tablename__ = "session_doses"

    session_id: Mapped[uuid.UUID] = mapped_column(
        ForeignKey("therapy_sessions.id", ondelete="CASCADE"), primary_key=True
    )
    computed_at: Mapped[dt.datetime] = mapped_column(default=utcnow)
    dose_version: Mapped[str] = mapped_column(String(16))
    runs: Mapped[list[dict[str, Any]]] = mapped_column(JSON)
