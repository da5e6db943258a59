"""Object-level access: a therapist reaches only their own patients; researchers read all,
pseudonymised (layer: backend app). A denied or unknown id is the same 404 with the same text
(the existence of another therapist's patient or session is not confirmed), and the denial is
logged and audited.

:func:`may_read_patient` is the one rule for reading a patient's data; the REST routes
(through :func:`patient_for` and friends), the live stream and the 3D view all call it.
Stopping the robot is allowed to every credential (:data:`StopCaller`): whatever can drive
the arm must be able to stop it.
"""

from __future__ import annotations

import logging
import uuid
from typing import Annotated

from fastapi import Depends, HTTPException, status
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.context import AppContext
from backend.app.db.models import Patient, Prescription, Role, TherapySession
from backend.app.deps import Principal, PrincipalDep, Scope

__all__ = [
    "StopCaller",
    "close_live",
    "may_read_notes",
    "may_read_patient",
    "may_watch_robot",
    "may_write_patient",
    "not_found",
    "open_live",
    "patient_for",
    "prescription_for",
    "session_for",
    "viewable_session",
]

_log = logging.getLogger(__name__)


def not_found(what: str) -> HTTPException:
    return HTTPException(status.HTTP_404_NOT_FOUND, detail=f"{what} not found")


def may_read_patient(p: Principal, therapist_id: uuid.UUID) -> bool:
    """Whether ``p`` may read the data of a patient of therapist ``therapist_id``: the
    therapist themself, or a researcher (pseudonymised); an API token needs the read scope.
    Admins manage accounts, not clinical data."""
    if Scope.READ not in p.scopes or p.password_change_required:
        return False
    if p.role is Role.THERAPIST:
        return therapist_id == p.user_id
    return p.role is Role.RESEARCHER


def may_read_notes(p: Principal, therapist_id: uuid.UUID) -> bool:
    """Whether ``p`` may read the free-text notes (a session's note, the notes in a report)
    of a patient of therapist ``therapist_id``: only that therapist (researchers read the
    pseudonymised data without them)."""
    return may_read_patient(p, therapist_id) and p.role is Role.THERAPIST


def may_write_patient(p: Principal, therapist_id: uuid.UUID) -> bool:
    """Whether ``p`` may change a patient's data: only their own therapist."""
    return p.role is Role.THERAPIST and therapist_id == p.user_id


def viewable_session(db: Session, p: Principal, session_id: uuid.UUID) -> TherapySession | None:
    """The session if ``p`` may watch it (live stream, 3D view), else None. The same rule as
    ``GET /api/sessions/{id}``; no audit row (a viewer retries)."""
    row = db.get(TherapySession, session_id)
    if row is None:
        return None
    patient = db.get(Patient, row.patient_id)
    if patient is None or not may_read_patient(p, patient.therapist_id):
        return None
    return row


def may_watch_robot(ctx: AppContext, db: Session, p: Principal) -> bool:
    """Whether ``p`` may open the 3D view, which shows the session holding the robot (or the
    one that held it last): the REST rule for that session; with no session, any clinical
    role with a read scope (it then shows the arm only)."""
    ctl = ctx.sessions.control()
    sid = ctl.session_id if ctl is not None else ctx.sessions.last_holder()
    if sid is None:
        return (
            Scope.READ in p.scopes
            and not p.password_change_required
            and p.role in (Role.THERAPIST, Role.RESEARCHER)
        )
    return viewable_session(db, p, sid) is not None


def open_live(ctx: AppContext, p: Principal) -> bool:
    """Count one live-stream connection of ``p``'s user; False (and nothing counted) when they
    hold ``live_connections_per_user`` already. Called on the event loop only."""
    n = ctx.live_connections.get(p.user_id, 0)
    if n >= ctx.settings.live_connections_per_user:
        return False
    ctx.live_connections[p.user_id] = n + 1
    return True


def close_live(ctx: AppContext, p: Principal) -> None:
    """End a connection :func:`open_live` counted."""
    n = ctx.live_connections.get(p.user_id, 0) - 1
    if n <= 0:
        ctx.live_connections.pop(p.user_id, None)
    else:
        ctx.live_connections[p.user_id] = n


async def _any_credential(p: PrincipalDep) -> Principal:
    return p


StopCaller = Annotated[Principal, Depends(_any_credential)]
"""Any authenticated caller, API tokens of every scope included (read, write, control)."""


def _deny(
    ctx: AppContext, p: Principal, patient_id: uuid.UUID, target: str, what: str
) -> HTTPException:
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
    return not_found(what)


def patient_for(
    ctx: AppContext, db: Session, p: Principal, patient_id: uuid.UUID, *, write: bool = False
) -> Patient:
    """The patient, if ``p`` may read it (or write it, with ``write``); else 404."""
    return _patient(ctx, db, p, patient_id, write=write, what="patient")


def _patient(
    ctx: AppContext, db: Session, p: Principal, patient_id: uuid.UUID, *, write: bool, what: str
) -> Patient:
    row = db.get(Patient, patient_id)
    if row is None:
        raise not_found(what)
    # Role-level rules (a researcher's write, a token's scope) are the route's dependency's;
    # here only whose patient it is.
    if may_write_patient(p, row.therapist_id):
        return row
    if p.role is Role.RESEARCHER and not write:
        return row
    raise _deny(ctx, p, patient_id, f"patient {patient_id}", what)


def prescription_for(
    ctx: AppContext, db: Session, p: Principal, prescription_id: uuid.UUID, *, write: bool = False
) -> Prescription:
    row = db.get(Prescription, prescription_id)
    if row is None:
        raise not_found("prescription")
    _patient(ctx, db, p, row.patient_id, write=write, what="prescription")
    return row


def session_for(
    ctx: AppContext, db: Session, p: Principal, session_id: uuid.UUID, *, write: bool = False
) -> TherapySession:
    row = db.get(TherapySession, session_id)
    if row is None:
        raise not_found("session")
    _patient(ctx, db, p, row.patient_id, write=write, what="session")
    return row
