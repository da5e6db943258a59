"""Patients: create, read, update caps, export, erase (layer: backend app).

Therapists reach their own patients; researchers read every patient without the free-text
notes; admins none. Caps may only tighten the clinic's.
"""

from __future__ import annotations

import math
import secrets
import uuid

from fastapi import APIRouter, HTTPException, Response, status
from sqlalchemy import select

from backend.app import audit
from backend.app.access import may_read_notes, patient_for
from backend.app.api.convert import (
    note_public,
    patient_public,
    prescription_public,
    session_public,
)
from backend.app.context import AppContext
from backend.app.db.models import (
    Patient,
    Role,
    SessionEvent,
    SessionNote,
    TherapyPlan,
    TherapySession,
    utcnow,
)
from backend.app.deps import Clinical, CtxDep, ReadDb, TherapistWrite, short_read
from backend.app.plans import plan_public
from backend.app.schemas.clinical import (
    PatientCaps,
    PatientCreate,
    PatientExport,
    PatientPublic,
    PatientUpdate,
    SessionEventPublic,
)
from backend.app.schemas.common import errors
from backend.app.sessions import ACTIVE

router = APIRouter(prefix="/patients", tags=["patients"])

_CODE_ALPHABET = "ABCDEFGHJKLMNPQRSTUVWXYZ23456789"


def _new_code() -> str:
    return "P-" + "".join(secrets.choice(_CODE_ALPHABET) for _ in range(8))


def check_caps(ctx: AppContext, caps: PatientCaps) -> None:
    """422 unless every cap is at most the clinic's and the workspace inside the joint
    limits."""
    s = ctx.settings
    g = s.geometry()
    problems: list[str] = []
    if caps.k_max_n_per_m is not None and caps.k_max_n_per_m > s.clinic_k_max_n_per_m:
        problems.append(
            f"k_max_n_per_m {caps.k_max_n_per_m} exceeds the clinic cap {s.clinic_k_max_n_per_m}"
        )
    if caps.force_max_n is not None and caps.force_max_n > s.clinic_force_max_n:
        problems.append(
            f"force_max_n {caps.force_max_n} exceeds the clinic cap {s.clinic_force_max_n}"
        )
    for i in (0, 1):
        if caps.q_min_rad is not None and caps.q_min_rad[i] < g.q_min_rad[i]:
            problems.append(
                f"q_min_rad[{i}] {caps.q_min_rad[i]} is below the joint limit {g.q_min_rad[i]}"
            )
        if caps.q_max_rad is not None and caps.q_max_rad[i] > g.q_max_rad[i]:
            problems.append(
                f"q_max_rad[{i}] {caps.q_max_rad[i]} is above the joint limit {g.q_max_rad[i]}"
            )
    lo = caps.q_min_rad or list(g.q_min_rad)
    hi = caps.q_max_rad or list(g.q_max_rad)
    if not all(a < b for a, b in zip(lo, hi, strict=True)):
        problems.append("the workspace is empty: q_min_rad must be below q_max_rad")
    if any(not math.isfinite(v) for v in (*lo, *hi)):
        problems.append("the workspace must be finite")
    if problems:
        raise HTTPException(
            status.HTTP_422_UNPROCESSABLE_CONTENT,
            detail="patient caps may only tighten the clinic's: " + "; ".join(problems),
        )


def _caps_dict(p: Patient) -> dict[str, object]:
    return {
        "k_max_n_per_m": p.k_max_n_per_m,
        "force_max_n": p.force_max_n,
        "q_min_rad": p.q_min_rad,
        "q_max_rad": p.q_max_rad,
    }


@router.get(
    "", response_model=list[PatientPublic], responses=errors(401, 403), summary="List patients"
)
@short_read
def list_patients(p: Clinical, db: ReadDb) -> list[PatientPublic]:
    """A therapist's own patients; for researchers every patient, without notes."""
    q = select(Patient).order_by(Patient.created_at)
    if p.role is Role.THERAPIST:
        q = q.where(Patient.therapist_id == p.user_id)
    return [patient_public(r, p) for r in db.scalars(q)]


@router.post(
    "",
    response_model=PatientPublic,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 422),
    summary="Create a patient (assigned to the calling therapist)",
)
def create_patient(body: PatientCreate, p: TherapistWrite, ctx: CtxDep) -> PatientPublic:
    check_caps(ctx, body.caps)
    with ctx.db.writer() as s:
        code = _new_code()
        while s.scalar(select(Patient.id).where(Patient.code == code)) is not None:
            code = _new_code()
        row = Patient(
            code=code,
            therapist_id=p.user_id,
            affected_side=body.affected_side,
            notes=body.notes,
            k_max_n_per_m=body.caps.k_max_n_per_m,
            force_max_n=body.caps.force_max_n,
            q_min_rad=body.caps.q_min_rad,
            q_max_rad=body.caps.q_max_rad,
            retention_hold=body.retention_hold,
        )
        s.add(row)
        s.flush()
        audit.record_by(
            s,
            p,
            action="patient.create",
            patient_id=row.id,
            target=f"patient {row.id}",
            to_value={"caps": _caps_dict(row), "affected_side": str(row.affected_side)},
        )
        return patient_public(row, p)


@router.get(
    "/{patient_id}",
    response_model=PatientPublic,
    responses=errors(401, 403, 404, 422),
    summary="Read a patient",
)
@short_read
def read_patient(patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> PatientPublic:
    return patient_public(patient_for(ctx, db, p, patient_id), p)


@router.patch(
    "/{patient_id}",
    response_model=PatientPublic,
    responses=errors(401, 403, 404, 422),
    summary="Change a patient's side, notes, caps or retention flag",
)
def update_patient(
    patient_id: uuid.UUID, body: PatientUpdate, p: TherapistWrite, ctx: CtxDep
) -> PatientPublic:
    if body.caps is not None:
        check_caps(ctx, body.caps)
    with ctx.db.writer() as s:
        row = patient_for(ctx, s, p, patient_id, write=True)
        before: dict[str, object] = {"caps": _caps_dict(row), "retention_hold": row.retention_hold}
        if body.affected_side is not None:
            before["affected_side"] = str(row.affected_side)
            row.affected_side = body.affected_side
        if body.notes is not None:
            row.notes = body.notes
        if body.caps is not None:
            row.k_max_n_per_m = body.caps.k_max_n_per_m
            row.force_max_n = body.caps.force_max_n
            row.q_min_rad = body.caps.q_min_rad
            row.q_max_rad = body.caps.q_max_rad
        if body.retention_hold is not None:
            row.retention_hold = body.retention_hold
        row.updated_at = utcnow()
        after: dict[str, object] = {"caps": _caps_dict(row), "retention_hold": row.retention_hold}
        if body.affected_side is not None:
            after["affected_side"] = str(row.affected_side)
        if body.notes is not None:
            after["notes"] = "changed"
        audit.record_by(
            s,
            p,
            action="patient.update",
            patient_id=row.id,
            target=f"patient {row.id}",
            from_value=before,
            to_value=after,
        )
        return patient_public(row, p)


@router.delete(
    "/{patient_id}",
    status_code=status.HTTP_204_NO_CONTENT,
    responses=errors(401, 403, 404, 409, 422),
    summary="Erase a patient and everything recorded about them",
)
def erase_patient(patient_id: uuid.UUID, p: TherapistWrite, ctx: CtxDep) -> Response:
    """Cascading erasure (prescriptions, sessions, events, recordings). 409 while the
    retention flag is set or a session of the patient holds the robot."""
    with ctx.db.writer() as s:
        row = patient_for(ctx, s, p, patient_id, write=True)
        if row.retention_hold:
            raise HTTPException(
                status.HTTP_409_CONFLICT,
                detail="the patient's records are under a retention hold: clear it first",
            )
        active = s.scalar(
            select(TherapySession.id).where(
                TherapySession.patient_id == row.id, TherapySession.state.in_(ACTIVE)
            )
        )
        if active is not None:
            raise HTTPException(
                status.HTTP_409_CONFLICT, detail=f"session {active} is active: end it first"
            )
        s.delete(row)
        audit.record_by(
            s,
            p,
            action="patient.erase",
            patient_id=patient_id,
            target=f"patient {patient_id}",
        )
    return Response(status_code=status.HTTP_204_NO_CONTENT)


@router.get(
    "/{patient_id}/export",
    response_model=PatientExport,
    responses=errors(401, 403, 404, 422),
    summary="Export a patient's records (JSON; recordings via the session routes)",
)
def export_patient(patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> PatientExport:
    row = patient_for(ctx, db, p, patient_id)
    sessions = list(row.sessions)
    events: dict[str, list[SessionEventPublic]] = {}
    for sess in sessions:
        evs = db.scalars(
            select(SessionEvent).where(SessionEvent.session_id == sess.id).order_by(SessionEvent.id)
        )
        events[str(sess.id)] = [SessionEventPublic.model_validate(e) for e in evs]
    plans = db.scalars(
        select(TherapyPlan)
        .where(TherapyPlan.patient_id == row.id)
        .order_by(TherapyPlan.archived, TherapyPlan.updated_at.desc())
    )
    notes = None
    if may_read_notes(p, row.therapist_id):
        notes = [
            note_public(db, n.session_id, n)
            for n in db.scalars(
                select(SessionNote)
                .join(TherapySession, TherapySession.id == SessionNote.session_id)
                .where(TherapySession.patient_id == row.id)
                .order_by(TherapySession.created_at)
            )
        ]
    audit.record_now(
        ctx.db, p, action="patient.export", patient_id=row.id, target=f"patient {row.id}"
    )
    return PatientExport(
        patient=patient_public(row, p),
        prescriptions=[prescription_public(x) for x in row.prescriptions],
        sessions=[session_public(ctx, db, x) for x in sessions],
        events=events,
        plans=[plan_public(db, x) for x in plans],
        notes=notes,
    )
