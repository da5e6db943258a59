"""Therapy dose: repetitions, exercise, moving and assisted time per session, exercise kind and
week (layer: backend app; the rule is :mod:`backend.outcomes.dose`, stated in ``method``).
Read-only: therapists (their own patients) and researchers."""

from __future__ import annotations

import datetime as dt
import uuid
from typing import Annotated

from fastapi import APIRouter, Query

from backend.app.access import patient_for, session_for
from backend.app.deps import Clinical, CtxDep, ReadDb
from backend.app.doses import dose_for, dose_json, method_json, patient_dose_json
from backend.app.schemas.clinic import PatientDoseOut, SessionDoseOut
from backend.app.schemas.common import errors
from backend.app.services.errors import InvalidInputError

router = APIRouter(tags=["dose"])


@router.get(
    "/sessions/{session_id}/dose",
    response_model=SessionDoseOut,
    responses=errors(401, 403, 404, 422),
    summary="The session's dose: repetitions, exercise, moving and assisted time",
)
def session_dose(session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> SessionDoseOut:
    """In total, per exercise kind and per exercise run; computed from the recording, stored
    once the session has ended (``cached``). A session without exercises has a zero dose."""
    row = session_for(ctx, db, p, session_id)
    runs, cached = dose_for(ctx.db, row)
    return SessionDoseOut.model_validate(
        {"session_id": row.id, **dose_json(runs), "cached": cached, **method_json()}
    )


@router.get(
    "/patients/{patient_id}/dose",
    response_model=PatientDoseOut,
    responses=errors(401, 403, 404, 422),
    summary="The patient's dose per session, exercise kind and week over a date range",
)
def patient_dose(
    patient_id: uuid.UUID,
    p: Clinical,
    ctx: CtxDep,
    db: ReadDb,
    date_from: Annotated[dt.date | None, Query(description="first day (UTC), inclusive")] = None,
    date_to: Annotated[dt.date | None, Query(description="last day (UTC), inclusive")] = None,
) -> PatientDoseOut:
    """Ended sessions whose start falls in the range; weeks are ISO weeks (Monday, UTC)."""
    if date_from is not None and date_to is not None and date_to < date_from:
        raise InvalidInputError("the range's last day is before its first day")
    patient = patient_for(ctx, db, p, patient_id)
    return PatientDoseOut.model_validate(
        patient_dose_json(ctx.db, db, patient.id, date_from, date_to)
    )
