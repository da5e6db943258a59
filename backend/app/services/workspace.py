"""The patient's recorded workspace: recording it in a session, reading the latest version
(layer: backend app, below the routes; the geometry is :mod:`backend.app.workspace`).

Recording: in a session that holds the robot with the motors armed, the lease holder starts
it (the control process's clock at that moment is kept on the holding), guides the patient's
hand around with a compliant prescription or a free-exploration exercise, and saves it: the
hand positions the session recorded since then become the next version of the patient's
workspace (audited). A session that ends meanwhile drops the unsaved recording.
"""

from __future__ import annotations

import uuid

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.access import session_for
from backend.app.context import AppContext
from backend.app.db.models import PatientWorkspace, RecordingChunk, SessionState
from backend.app.principals import Principal
from backend.app.recording import decode_chunk
from backend.app.services.errors import InvalidInputError
from backend.app.sessions import SessionConflictError
from backend.app.workspace import Region, WorkspaceRecordingError, region_from_samples

__all__ = ["latest_region", "latest_workspace", "save_recording", "start_recording"]

_RECORDING_STATES = (SessionState.ARMED, SessionState.RUNNING)


def latest_workspace(db: Session, patient_id: uuid.UUID) -> PatientWorkspace | None:
    return db.scalars(
        select(PatientWorkspace)
        .where(PatientWorkspace.patient_id == patient_id)
        .order_by(PatientWorkspace.version.desc())
        .limit(1)
    ).first()


def latest_region(db: Session, patient_id: uuid.UUID) -> Region | None:
    """The patient's latest recorded workspace (None: none recorded yet)."""
    row = latest_workspace(db, patient_id)
    return None if row is None else Region.of(row.polygon_m)


def start_recording(ctx: AppContext, p: Principal, session_id: uuid.UUID) -> float:
    """Start recording the workspace from now; returns the control process's time it starts.

    Raises:
        SessionConflictError: the session does not hold the robot with the motors armed, or
            another client holds its lease (409).
    """
    with ctx.db.reader() as s:
        row = session_for(ctx, s, p, session_id, write=True)
        state = row.state
    c = ctx.sessions.machine.holder_control(session_id, p.credential_id)
    if state not in _RECORDING_STATES:
        raise SessionConflictError(
            f"the session is {state}: arm the motors (a low stiffness lets the hand move "
            "freely), then record the workspace"
        )
    st = ctx.robot.latest()
    if st is None:
        raise SessionConflictError("the robot reports no state yet: try again in a moment")
    c.workspace_since_s = st.t_monotonic_s
    return st.t_monotonic_s


def _hand_positions(db: Session, session_id: uuid.UUID, since_s: float) -> NDArray[np.float64]:
    ids = db.scalars(
        select(RecordingChunk.id)
        .where(RecordingChunk.session_id == session_id)
        .order_by(RecordingChunk.seq)
    ).all()
    parts: list[NDArray[np.float64]] = []
    for cid in ids:
        chunk = db.get(RecordingChunk, cid)
        if chunk is None:
            continue
        rows = decode_chunk(chunk.data, chunk.n_samples, chunk.codec)
        db.expunge(chunk)
        keep = rows["t_monotonic_s"] >= since_s
        if np.any(keep):
            parts.append(rows["p_m"][keep].astype(np.float64))
    return np.concatenate(parts) if parts else np.empty((0, 2))


def save_recording(ctx: AppContext, p: Principal, session_id: uuid.UUID) -> PatientWorkspace:
    """The hand positions recorded since :func:`start_recording` as the patient's next
    workspace version.

    Raises:
        SessionConflictError: no recording was started in this session (409).
        InvalidInputError: too few positions or too small a region (422; the recording goes
            on, so the therapist can guide the hand further and save again).
    """
    c = ctx.sessions.machine.holder_control(session_id, p.credential_id)
    since_s = c.workspace_since_s
    if since_s is None:
        raise SessionConflictError("start recording the workspace first")
    ctx.sessions.flush_recording(session_id)  # up to this moment, not to the last chunk
    with ctx.db.reader() as s:
        positions = _hand_positions(s, session_id, since_s)
    try:
        region = region_from_samples(positions)
    except WorkspaceRecordingError as exc:
        raise InvalidInputError(str(exc)) from exc
    try:
        ws = _store(ctx, p, session_id, region, len(positions))
    except IntegrityError as exc:  # another save took the same version number meanwhile
        raise SessionConflictError(
            "the workspace was saved at the same moment: save again"
        ) from exc
    c.workspace_since_s = None
    return ws


def _store(
    ctx: AppContext, p: Principal, session_id: uuid.UUID, region: Region, samples: int
) -> PatientWorkspace:
    with ctx.db.writer() as s:
        row = session_for(ctx, s, p, session_id, write=True)
        last = s.scalar(
            select(func.max(PatientWorkspace.version)).where(
                PatientWorkspace.patient_id == row.patient_id
            )
        )
        ws = PatientWorkspace(
            patient_id=row.patient_id,
            version=(last or 0) + 1,
            polygon_m=[[x, y] for x, y in region.polygon_m],
            samples=samples,
            session_id=row.id,
            created_by=p.user_id,
        )
        s.add(ws)
        s.flush()
        audit.record_by(
            s,
            p,
            action="patient.workspace",
            patient_id=row.patient_id,
            target=f"patient {row.patient_id}",
            to_value={
                "version": ws.version,
                "corners": len(region.polygon_m),
                "area_cm2": round(region.area_m2 * 1e4, 1),
                "session": str(row.id),
            },
        )
        s.expunge(ws)
    return ws
