"""Prescription changes shared by the routes and the 3D view (layer: backend app, below the
routes).

:func:`change_session_prescription` is behind both ``POST /api/sessions/{id}/prescription``
and the 3D view's Apply; :func:`retire_active` is what activating a version does to the
patient's previous active one.
"""

from __future__ import annotations

import uuid

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.access import not_found, session_for
from backend.app.api.convert import prescription_public
from backend.app.context import AppContext
from backend.app.db.models import Patient, Prescription, PrescriptionStatus
from backend.app.principals import Principal, may_control
from backend.app.schemas.clinical import PrescriptionPublic, SessionPrescriptionCreate
from backend.app.services.errors import InfeasiblePrescriptionError, NotPermittedError
from backend.app.services.mapping import map_for_patient
from backend.app.services.workspace import latest_region

__all__ = ["change_session_prescription", "retire_active"]


def retire_active(s: Session, patient_id: uuid.UUID) -> None:
    """Retire the patient's active prescription version(s), in the caller's transaction."""
    for old in s.scalars(
        select(Prescription).where(
            Prescription.patient_id == patient_id,
            Prescription.status == PrescriptionStatus.ACTIVE,
        )
    ):
        old.status = PrescriptionStatus.RETIRED


def change_session_prescription(
    ctx: AppContext, p: Principal, session_id: uuid.UUID, body: SessionPrescriptionCreate
) -> PrescriptionPublic:
    """A new prescription version for the session's patient, mapped under the patient's caps,
    activated (the previous active one retired, audited) and made the session's; while the
    session runs on the robot the control process ramps to it.

    Raises:
        NotPermittedError: not a therapist with the control scope.
        HTTPException: 404, not the caller's session.
        InfeasiblePrescriptionError: infeasible under the patient's caps (nothing written).
        InvalidInputError: a request the mapper cannot map.
        SessionConflictError: the session ended, another client holds its lease, or the
            control process refused it (nothing written).
        RobotUnavailableError: no control process.
    """
    if not may_control(p):
        raise NotPermittedError("only a therapist with control may do this")
    with ctx.db.reader() as s:
        row = session_for(ctx, s, p, session_id, write=True)
        patient = s.get(Patient, row.patient_id)
        region = None if patient is None else latest_region(s, patient.id)
    if patient is None:
        raise not_found("session")
    result = map_for_patient(ctx.settings, patient, body, region)
    if not result.feasible:
        raise InfeasiblePrescriptionError(
            "the prescription is infeasible under the patient's caps: nothing was changed",
            result.violations,
        )
    rx = ctx.sessions.change_prescription(
        session_id,
        holder=p.credential_id,
        user_id=p.user_id,
        actor=p.username,
        request=body.model_dump(mode="json"),
        result=result.model_dump(mode="json"),
    )
    return prescription_public(rx)
