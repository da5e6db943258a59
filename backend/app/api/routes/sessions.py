"""Therapy sessions: create, transitions, lease heartbeat, e-stop, prescription changes,
recording export (layer: backend app). See :mod:`backend.app.sessions` for the state machine and
the lease; the prescription change is
:func:`backend.app.services.prescriptions.change_session_prescription`, shared with the 3D
view's Apply button.

Each transition of :data:`backend.app.sessions.ACTIONS` is its own route,
``POST /sessions/{id}/<transition>``, made from that table (a new transition there gets its
route here without an edit). Conflicts (409) and an unavailable robot (503) are answered by
the handlers of :mod:`backend.app.api.errors`.
"""

from __future__ import annotations

import uuid
from collections.abc import Callable, Iterator

from fastapi import APIRouter, HTTPException, status
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.access import StopCaller, patient_for, session_for
from backend.app.api.convert import prescription_public, session_public
from backend.app.context import AppContext
from backend.app.db.models import (
    Patient,
    Prescription,
    PrescriptionStatus,
    RecordingChunk,
    Role,
    SessionEvent,
    SessionState,
    TherapySession,
)
from backend.app.deps import (
    Clinical,
    CtxDep,
    ReadDb,
    TherapistControl,
    Via,
    short_read,
)
from backend.app.recording import CODEC_ID, csv_header, iter_csv
from backend.app.schemas.clinical import (
    ExternalForce,
    LeasePublic,
    PrescriptionPublic,
    RecordingMetadata,
    SessionCreate,
    SessionEventPublic,
    SessionPrescriptionCreate,
    SessionPublic,
)
from backend.app.schemas.common import errors
from backend.app.services.prescriptions import change_session_prescription
from backend.app.services.workspace import latest_region
from backend.app.sessions import ACTIONS, Transition, require_recording

router = APIRouter(tags=["sessions"])

_PASSWORD_ONLY = {Transition.ARM: "arming needs a therapist's password log-in"}
"""Transitions an API token may not make (scripts can run an armed session, never arm it),
and the refusal."""


def _check_region(s: Session, patient_id: uuid.UUID, rx: Prescription) -> None:
    """A workspace recorded after the prescription was activated may leave its hand position
    outside: a session does not start there (409, in cm)."""
    region = latest_region(s, patient_id)
    p0 = rx.result.get("p0_m") if isinstance(rx.result, dict) else None
    if region is None or p0 is None:
        return
    why = region.refusal("the prescription's hand position", (float(p0[0]), float(p0[1])))
    if why is not None:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            detail=f"{why} (it was recorded after prescription v{rx.version} was activated): "
            "save a new version with the hand inside it",
        )


@router.post(
    "/patients/{patient_id}/sessions",
    response_model=SessionPublic,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 404, 409, 422),
    summary="Create a session for an active prescription of the patient",
)
def create_session(
    patient_id: uuid.UUID, body: SessionCreate, p: TherapistControl, ctx: CtxDep
) -> SessionPublic:
    with ctx.db.writer() as s:
        patient = patient_for(ctx, s, p, patient_id, write=True)
        rx = s.get(Prescription, body.prescription_id)
        if rx is None or rx.patient_id != patient.id:
            raise HTTPException(status.HTTP_404_NOT_FOUND, detail="prescription not found")
        if rx.status is not PrescriptionStatus.ACTIVE:
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                detail=f"prescription v{rx.version} is {rx.status}: activate a feasible one",
            )
        _check_region(s, patient.id, rx)
        row = TherapySession(
            patient_id=patient.id,
            prescription_id=rx.id,
            therapist_id=p.user_id,
            state=SessionState.CREATED,
            versions={"service": "0.1.0", **ctx.robot.versions()},
            limits=_limits(ctx, patient),
        )
        s.add(row)
        s.flush()
        s.add(
            SessionEvent(
                session_id=row.id, source="service", kind="created", message=f"by {p.username}"
            )
        )
        # the patient's sessions nobody started are replaced by this one (none left behind)
        ctx.sessions.end_created_for(
            s, patient.id, new_id=row.id, actor=p.username, actor_id=p.user_id
        )
        audit.record_by(
            s,
            p,
            action="session.create",
            patient_id=patient.id,
            target=f"session {row.id}",
            to_value={"state": "created", "prescription_version": rx.version},
        )
        s.flush()
        return session_public(ctx, s, row)


def _limits(ctx: AppContext, patient: Patient) -> dict[str, object]:
    st = ctx.settings
    return {
        "clinic": {
            "k_max_n_per_m": st.clinic_k_max_n_per_m,
            "force_max_n": st.clinic_force_max_n,
            "min_singularity_margin_rad": st.clinic_min_singularity_margin_rad,
            "kp_max_nm_per_rad": st.kp_max_nm_per_rad,
            "kd_max_nms_per_rad": st.kd_max_nms_per_rad,
            "torque_peak_nm": st.torque_peak_nm,
        },
        "patient": {
            "k_max_n_per_m": patient.k_max_n_per_m,
            "force_max_n": patient.force_max_n,
            "q_min_rad": patient.q_min_rad,
            "q_max_rad": patient.q_max_rad,
        },
    }


@router.get(
    "/patients/{patient_id}/sessions",
    response_model=list[SessionPublic],
    responses=errors(401, 403, 404, 422),
    summary="A patient's sessions",
)
def list_sessions(
    patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> list[SessionPublic]:
    patient = patient_for(ctx, db, p, patient_id)
    rows = db.scalars(
        select(TherapySession)
        .where(TherapySession.patient_id == patient.id)
        .order_by(TherapySession.created_at)
    )
    return [session_public(ctx, db, r) for r in rows]


@router.get(
    "/sessions/{session_id}",
    response_model=SessionPublic,
    responses=errors(401, 403, 404, 422),
    summary="Read a session",
)
@short_read
def read_session(session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> SessionPublic:
    return session_public(ctx, db, session_for(ctx, db, p, session_id))


@router.post(
    "/sessions/{session_id}/heartbeat",
    response_model=LeasePublic,
    responses=errors(401, 403, 404, 409, 422),
    summary="Renew the control lease (the controlling client, about every second)",
)
def heartbeat(session_id: uuid.UUID, p: TherapistControl, ctx: CtxDep, db: ReadDb) -> LeasePublic:
    session_for(ctx, db, p, session_id, write=True)
    return LeasePublic(lease_remaining_s=ctx.sessions.heartbeat(session_id, holder=p.credential_id))


def _reread(ctx: CtxDep, db: ReadDb, session_id: uuid.UUID) -> SessionPublic:
    """The session as the manager just wrote it (the read session's copy is dropped)."""
    db.expire_all()
    fresh = db.get(TherapySession, session_id)
    if fresh is None:
        raise RuntimeError(f"session {session_id} vanished while it was being changed")
    return session_public(ctx, db, fresh)


@router.post(
    "/sessions/{session_id}/estop",
    response_model=SessionPublic,
    responses=errors(401, 404, 422, 503),
    summary="Software e-stop (any authenticated user who can see the session)",
)
async def estop_session(
    session_id: uuid.UUID, p: StopCaller, ctx: CtxDep, db: ReadDb
) -> SessionPublic:
    """The control process goes to the safe state within one control cycle, whatever the
    session's state; an active session is aborted. The hardware e-stop is independent of
    this.

    For the session that holds the robot, the e-stop is sent on the event loop as soon as the
    caller is authenticated and seen to be allowed (from memory: no database, no thread-pool
    wait), so a busy service does not delay it; the session is aborted after that."""
    ctl = ctx.sessions.control()
    t_sent: float | None = None
    if ctl is not None and (
        ctl.session_id == session_id
        and (p.role in (Role.ADMIN, Role.RESEARCHER) or ctl.therapist_id == p.user_id)
    ):
        t_sent = ctx.sessions.estop_now(actor=p.username)

    def rest() -> SessionPublic:
        if p.role is Role.ADMIN:
            row = db.get(TherapySession, session_id)
            if row is None:
                raise HTTPException(status.HTTP_404_NOT_FOUND, detail="session not found")
        else:
            row = session_for(ctx, db, p, session_id)
        ctx.sessions.estop(session_id, actor=p.username, user_id=p.user_id, sent_at_s=t_sent)
        return _reread(ctx, db, row.id)

    return await run_in_threadpool(rest)


@router.post(
    "/sessions/{session_id}/external-force",
    response_model=SessionPublic,
    responses=errors(401, 403, 404, 409, 422, 503),
    summary="Simulated arm only: push the endpoint with the virtual patient's hand",
)
def external_force(
    session_id: uuid.UUID, body: ExternalForce, p: TherapistControl, ctx: CtxDep, db: ReadDb
) -> SessionPublic:
    row = session_for(ctx, db, p, session_id, write=True)
    ctl = ctx.sessions.control()
    if ctl is None or ctl.session_id != row.id:
        raise HTTPException(status.HTTP_409_CONFLICT, detail="this session does not hold the robot")
    ctx.sessions.external_force(row.id, holder=p.credential_id, f_n=(body.f_n[0], body.f_n[1]))
    return session_public(ctx, db, row)


@router.post(
    "/sessions/{session_id}/prescription",
    response_model=PrescriptionPublic,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 404, 409, 422, 503),
    summary="Change the session's prescription (new active version; ramped while running)",
)
def session_prescription(
    session_id: uuid.UUID, body: SessionPrescriptionCreate, p: TherapistControl, ctx: CtxDep
) -> PrescriptionPublic:
    """Creates a new prescription version for the session's patient, mapped with the patient's
    caps, and activates it (the previous active version is retired; both are audited). An
    infeasible prescription is a 409 with the violations and nothing is written. While the
    session holds the robot only the client holding its control lease may do this (409
    otherwise); while it is **running** the control process ramps to the new prescription
    before the version is written; while armed or paused the arm keeps holding and the next
    ``start`` / ``resume`` renders it. An ended or aborted session is a 409."""
    return change_session_prescription(ctx, p, session_id, body)


def _transition_route(action: Transition) -> Callable[..., SessionPublic]:
    """``POST /sessions/{id}/<action>``: run ``action`` of :data:`ACTIONS` on the session."""

    def run(session_id: uuid.UUID, p: TherapistControl, ctx: CtxDep, db: ReadDb) -> SessionPublic:
        row = session_for(ctx, db, p, session_id, write=True)
        if action in _PASSWORD_ONLY and p.via is not Via.PASSWORD:
            raise HTTPException(status.HTTP_403_FORBIDDEN, detail=_PASSWORD_ONLY[action])
        ctx.sessions.transition(
            row.id, action, holder=p.credential_id, user_id=p.user_id, actor=p.username
        )
        return _reread(ctx, db, row.id)

    run.__name__ = f"{action}_session"
    return run


_TRANSITIONS_DOC = """created →calibrate→ calibrated →arm→ armed →start→ running ⇄(pause/resume)
paused; end from any of them; ``recover`` acknowledges latched faults. An e-stop or a fault
stops the session (``stopped``, with ``stop_reason``): ``recover`` (or ``calibrate`` when
``needs_calibration``) →arm→ armed →resume→ running continues the same session and
recording. An illegal transition is a 409 that says which states allow it. Only the client
that calibrated the session holds its control lease. Arming needs a password log-in (scripts
with API tokens can run an armed session, never arm it)."""

for _action, (_allowed, _target) in ACTIONS.items():
    router.add_api_route(
        f"/sessions/{{session_id}}/{_action}",
        _transition_route(_action),
        methods=["POST"],
        response_model=SessionPublic,
        responses=errors(401, 403, 404, 409, 422, 503),
        summary=f"Session transition {_action}: {', '.join(sorted(_allowed))} → {_target}",
        description=_TRANSITIONS_DOC,
    )


@router.get(
    "/sessions/{session_id}/events",
    response_model=list[SessionEventPublic],
    responses=errors(401, 403, 404, 422),
    summary="The session's event log (transitions and the control process's safety events)",
)
def session_events(
    session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> list[SessionEventPublic]:
    row = session_for(ctx, db, p, session_id)
    evs = db.scalars(
        select(SessionEvent).where(SessionEvent.session_id == row.id).order_by(SessionEvent.id)
    )
    return [SessionEventPublic.model_validate(e) for e in evs]


@router.get(
    "/sessions/{session_id}/recording/metadata",
    response_model=RecordingMetadata,
    responses=errors(401, 403, 404, 422),
    summary="The recording's metadata: prescription, limits, versions, events, columns",
)
def recording_metadata(
    session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> RecordingMetadata:
    row = session_for(ctx, db, p, session_id)
    rx = db.get(Prescription, row.prescription_id)
    patient = db.get(Patient, row.patient_id)
    if rx is None or patient is None:  # foreign keys: both rows exist
        raise RuntimeError(f"session {session_id} lacks its prescription or patient row")
    evs = db.scalars(
        select(SessionEvent).where(SessionEvent.session_id == row.id).order_by(SessionEvent.id)
    )
    return RecordingMetadata(
        session=session_public(ctx, db, row),
        patient_code=patient.code,
        prescription=prescription_public(rx),
        limits=row.limits,
        versions=row.versions,
        events=[SessionEventPublic.model_validate(e) for e in evs],
        columns=csv_header().strip().split(","),
        codec=CODEC_ID,
    )


@router.get(
    "/sessions/{session_id}/recording.csv",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/csv": {}}, "description": "every recorded control cycle"},
        **errors(401, 403, 404, 409, 422),
    },
    summary="The black-box recording as CSV (streamed)",
)
def recording_csv(session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> StreamingResponse:
    """Streamed from a generator with its own database session, one chunk at a time. A
    session without recorded samples is a 409 ("no recording yet")."""
    row = session_for(ctx, db, p, session_id)
    require_recording(db, row.id)
    audit.record_now(
        ctx.db,
        p,
        action="recording.export",
        patient_id=row.patient_id,
        target=f"session {row.id}",
    )
    return StreamingResponse(
        _stream_chunks(ctx, row.id),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="session-{row.id}.csv"'},
    )


def _stream_chunks(ctx: AppContext, session_id: uuid.UUID) -> Iterator[str]:
    def chunks() -> Iterator[tuple[bytes, int, str]]:
        with ctx.db.reader() as s:
            ids = s.scalars(
                select(RecordingChunk.id)
                .where(RecordingChunk.session_id == session_id)
                .order_by(RecordingChunk.seq)
            ).all()
            for cid in ids:
                c = s.get(RecordingChunk, cid)
                if c is not None:
                    yield c.data, c.n_samples, c.codec
                    s.expunge(c)

    yield from iter_csv(chunks())
