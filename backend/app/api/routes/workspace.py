"""The patient's workspace, recorded by hand in a session (layer: backend app; the rules are
:mod:`backend.app.services.workspace`)."""

from __future__ import annotations

import uuid

from fastapi import APIRouter, HTTPException, status
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.access import patient_for
from backend.app.db.models import PatientWorkspace, User
from backend.app.deps import Clinical, CtxDep, ReadDb, TherapistControl
from backend.app.schemas.clinic import WorkspaceOut, WorkspaceRecordingOut
from backend.app.schemas.common import errors
from backend.app.services.workspace import latest_workspace, save_recording, start_recording
from backend.app.workspace import Region

router = APIRouter(tags=["workspace"])


def _public(db: Session, w: PatientWorkspace) -> WorkspaceOut:
    author = db.get(User, w.created_by)
    return WorkspaceOut(
        patient_id=w.patient_id,
        version=w.version,
        polygon_m=w.polygon_m,
        area_m2=Region.of(w.polygon_m).area_m2,
        samples=w.samples,
        session_id=w.session_id,
        created_at=w.created_at,
        created_by=None if author is None else author.username,
    )


@router.get(
    "/patients/{patient_id}/workspace",
    response_model=WorkspaceOut,
    responses=errors(401, 403, 404, 422),
    summary="The patient's latest recorded workspace (404 when none is recorded yet)",
)
def read_workspace(patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> WorkspaceOut:
    patient = patient_for(ctx, db, p, patient_id)
    w = latest_workspace(db, patient.id)
    if w is None:
        raise HTTPException(
            status.HTTP_404_NOT_FOUND,
            detail="no workspace is recorded for this patient yet: record it in a session",
        )
    return _public(db, w)


@router.get(
    "/patients/{patient_id}/workspaces",
    response_model=list[WorkspaceOut],
    responses=errors(401, 403, 404, 422),
    summary="Every recorded version of the patient's workspace (newest first)",
)
def list_workspaces(
    patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> list[WorkspaceOut]:
    patient = patient_for(ctx, db, p, patient_id)
    rows = db.scalars(
        select(PatientWorkspace)
        .where(PatientWorkspace.patient_id == patient.id)
        .order_by(PatientWorkspace.version.desc())
    )
    return [_public(db, w) for w in rows]


@router.post(
    "/sessions/{session_id}/workspace/record",
    response_model=WorkspaceRecordingOut,
    responses=errors(401, 403, 404, 409, 422),
    summary="Start recording the patient's workspace (the lease holder, motors armed)",
)
def record_workspace(
    session_id: uuid.UUID, p: TherapistControl, ctx: CtxDep
) -> WorkspaceRecordingOut:
    """From now on the hand positions this session records make the workspace: guide the
    patient's hand around the region they can reach (a low stiffness, or a free-exploration
    exercise), then save. Starting again restarts the recording."""
    start_recording(ctx, p, session_id)
    return WorkspaceRecordingOut(session_id=session_id, recording=True)


@router.post(
    "/sessions/{session_id}/workspace/save",
    response_model=WorkspaceOut,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 404, 409, 422),
    summary="Save the recorded hand positions as the patient's next workspace version",
)
def save_workspace(
    session_id: uuid.UUID, p: TherapistControl, ctx: CtxDep, db: ReadDb
) -> WorkspaceOut:
    """The hull of the hand positions recorded since "record" becomes the next version; from
    now on exercises and prescriptions of this patient are placed inside it. 422 when too few
    positions or too small a region were recorded (the recording goes on)."""
    w = save_recording(ctx, p, session_id)
    return _public(db, w)
