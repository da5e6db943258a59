"""Therapists' notes on sessions (layer: backend app). One free-text note per session, written
by a therapist who may change the patient's data, read by the patient's therapist only
(researchers never see free text); every change is audited as "changed", never with its text.
"""

from __future__ import annotations

import uuid

from fastapi import APIRouter, HTTPException, status
from sqlalchemy import select

from backend.app import audit
from backend.app.access import may_read_notes, patient_for, session_for
from backend.app.api.convert import note_public
from backend.app.db.models import SessionNote, TherapySession, utcnow
from backend.app.deps import Clinical, CtxDep, ReadDb, TherapistWrite
from backend.app.schemas.clinic import SessionNoteIn, SessionNoteOut
from backend.app.schemas.common import errors

router = APIRouter(tags=["notes"])

_NOT_YOURS = HTTPException(
    status.HTTP_403_FORBIDDEN, detail="notes are for the patient's therapist only"
)


@router.get(
    "/sessions/{session_id}/note",
    response_model=SessionNoteOut,
    responses=errors(401, 403, 404, 422),
    summary="The therapist's note on a session (empty when none)",
)
def read_note(session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> SessionNoteOut:
    row = session_for(ctx, db, p, session_id)
    if not may_read_notes(p, row.patient.therapist_id):
        raise _NOT_YOURS
    return note_public(db, row.id, db.get(SessionNote, row.id))


@router.put(
    "/sessions/{session_id}/note",
    response_model=SessionNoteOut,
    responses=errors(401, 403, 404, 422),
    summary="Write the therapist's note on a session (an empty text removes it)",
)
def write_note(
    session_id: uuid.UUID, body: SessionNoteIn, p: TherapistWrite, ctx: CtxDep
) -> SessionNoteOut:
    text = body.text.strip()
    with ctx.db.writer() as s:
        row = session_for(ctx, s, p, session_id, write=True)
        note = s.get(SessionNote, row.id)
        before = "empty" if note is None else "set"
        if not text:
            if note is not None:
                s.delete(note)
            note = None
        elif note is None:
            note = SessionNote(session_id=row.id, text=text, updated_by=p.user_id)
            s.add(note)
        else:
            note.text, note.updated_by, note.updated_at = text, p.user_id, utcnow()
        audit.record_by(
            s,
            p,
            action="session.note",
            patient_id=row.patient_id,
            target=f"session {row.id}",
            from_value={"note": before},
            to_value={"note": "changed" if text else "removed", "characters": len(text)},
        )
        s.flush()
        return note_public(s, row.id, note)


@router.get(
    "/patients/{patient_id}/notes",
    response_model=list[SessionNoteOut],
    responses=errors(401, 403, 404, 422),
    summary="The therapist's notes on all of a patient's sessions",
)
def patient_notes(
    patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> list[SessionNoteOut]:
    patient = patient_for(ctx, db, p, patient_id)
    if not may_read_notes(p, patient.therapist_id):
        raise _NOT_YOURS
    notes = db.scalars(
        select(SessionNote)
        .join(TherapySession, TherapySession.id == SessionNote.session_id)
        .where(TherapySession.patient_id == patient.id)
        .order_by(TherapySession.created_at)
    )
    return [note_public(db, n.session_id, n) for n in notes]
