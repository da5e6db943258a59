"""Object-level access: a therapist reaches only their own patients; researchers read all,
pseudonymised (layer: backend app). A denied or unknown id is the same 404 (the existence of
another therapist's patient is not confirmed), and the denial is logged and audited.
"""

from __future__ import annotations

import logging
import uuid

from fastapi import HTTPException, status
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.context import AppContext
from backend.app.db.models import Patient, Prescription, Role, TherapySession
from backend.app.deps import Principal

__all__ = ["not_found", "patient_for", "prescription_for", "session_for"]

_log = logging.getLogger(__name__)


def not_found(what: str) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"{what} not found")


def _deny(ctx: AppContext, p: Principal, patient_id: uuid.UUID, target: str) -> HTTPException:
    _log.warning("access denied: %s (%s) to %s", p.username, p.role, target)
    with ctx.db.writer() as s:
        audit.record(
            s,
            actor_id=p.user_id,
            actor=p.username,
            action="access.denied",
            outcome="denied",
            patient_id=patient_id,
            target=target,
        )
    return not_found(target.split(" ")[0])


def patient_for(
    ctx: AppContext, db: Session, p: Principal, patient_id: uuid.UUID, *, write: bool = False
) -> Patient:
    """The patient, if ``p`` may read it (or write it, with ``write``); else 404."""
    row = db.get(Patient, patient_id)
    if row is None:
        raise not_found("patient")
    if p.role is Role.THERAPIST and row.therapist_id == p.user_id:
        return row
    if p.role is Role.RESEARCHER and not write:
        return row
    raise _deny(ctx, p, patient_id, f"patient {patient_id}")


def prescription_for(
    ctx: AppContext, db: Session, p: Principal, prescription_id: uuid.UUID, *, write: bool = False
) -> Prescription:
    row = db.get(Prescription, prescription_id)
    if row is None:
        raise not_found("prescription")
    patient_for(ctx, db, p, row.patient_id, write=write)
    return row


def session_for(
    ctx: AppContext, db: Session, p: Principal, session_id: uuid.UUID, *, write: bool = False
) -> TherapySession:
    row = db.get(TherapySession, session_id)
    if row is None:
        raise not_found("session")
    patient_for(ctx, db, p, row.patient_id, write=write)
    return row
