"""Outcome measures of a session, a patient's progress, and their CSV / FHIR export (layer:
backend app). Read-only: therapists (their own patients) and researchers (pseudonymised: the
FHIR subject and the CSV carry the patient's code, never a name).

Values are in the display units of ``backend.outcomes.MEASURE_INFO`` (the workspace area in
cm², everything else SI); every name carries its unit.
"""

from __future__ import annotations

import json
import uuid

from fastapi import APIRouter, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.access import not_found, patient_for, session_for
from backend.app.context import AppContext
from backend.app.db.models import ExerciseRun, Patient, SessionOutcome, TherapySession
from backend.app.deps import Clinical, CtxDep, ReadDb
from backend.app.exercise_runs import describe, spec_from_json
from backend.app.outcome_measures import (
    ENDED,
    measures_json,
    outcome_for,
    progress_json,
    session_summary,
    store_outcome,
)
from backend.app.schemas.common import errors
from backend.app.schemas.exercises import ProgressOut, SessionMeasuresOut
from backend.app.sessions import require_recording
from backend.exercises import ExerciseError
from backend.outcomes import SessionSummary, fhir_bundle, progress, sessions_csv

router = APIRouter(tags=["outcomes"])


def _exercise_names(db: Session, session_id: uuid.UUID) -> str:
    names = []
    for run in db.scalars(
        select(ExerciseRun)
        .where(ExerciseRun.session_id == session_id)
        .order_by(ExerciseRun.t_started_monotonic_s)
    ):
        try:
            names.append(describe(spec_from_json(run.spec)))
        except (ExerciseError, KeyError, TypeError, ValueError):
            names.append("exercise")
    return "; ".join(names)


def _summaries(
    ctx: AppContext, db: Session, patient: Patient
) -> tuple[list[SessionSummary], list[SessionOutcome]]:
    """Every ended session of the patient that has measures (computed now where missing)."""
    summaries: list[SessionSummary] = []
    outcomes: list[SessionOutcome] = []
    rows = db.scalars(
        select(TherapySession)
        .where(TherapySession.patient_id == patient.id, TherapySession.state.in_(ENDED))
        .order_by(TherapySession.created_at)
    ).all()
    for row in rows:
        outcome = db.get(SessionOutcome, row.id) or store_outcome(ctx.db, row.id)
        if outcome is None:
            continue
        summaries.append(session_summary(outcome, row, patient, _exercise_names(db, row.id)))
        outcomes.append(outcome)
    return summaries, outcomes


@router.get(
    "/sessions/{session_id}/measures",
    response_model=SessionMeasuresOut,
    responses=errors(401, 403, 404, 409, 422),
    summary="The session's outcome measures (per session and per movement)",
)
def session_measures(
    session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> SessionMeasuresOut:
    """Computed from the session's recording during its exercises (one movement per trial);
    stored once the session has ended (``cached``). 409 while the recording has no exercise
    movement, and a 409 "no recording yet" without a recorded sample."""
    row = session_for(ctx, db, p, session_id)
    require_recording(db, row.id)
    outcome, cached = outcome_for(ctx.db, row)
    return SessionMeasuresOut.model_validate(measures_json(outcome, cached=cached))


@router.get(
    "/patients/{patient_id}/progress",
    response_model=ProgressOut,
    responses=errors(401, 403, 404, 422),
    summary="The patient's progress: measures per ended session and their trends",
)
def patient_progress(patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> ProgressOut:
    """One entry per ended session with measures, in time order, and a trend (least-squares
    slope per session) per measure with the assistance trends beside it:
    ``gain_with_more_help`` flags an improvement that came with rising assistance."""
    patient = patient_for(ctx, db, p, patient_id)
    summaries, outcomes = _summaries(ctx, db, patient)
    return ProgressOut.model_validate(
        progress_json(patient.id, summaries, outcomes, progress(summaries))
    )


@router.get(
    "/patients/{patient_id}/progress.csv",
    response_class=Response,
    responses={
        200: {
            "content": {"text/csv": {"schema": {"type": "string"}}},
            "description": "one row per ended session with measures, display units",
        },
        **errors(401, 403, 404, 422),
    },
    summary="The patient's measures per session as CSV",
)
def patient_progress_csv(patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> Response:
    patient = patient_for(ctx, db, p, patient_id)
    summaries, _outcomes = _summaries(ctx, db, patient)
    audit.record_now(
        ctx.db, p, action="outcomes.export", patient_id=patient.id, target="progress.csv"
    )
    return Response(
        content=sessions_csv(summaries),
        media_type="text/csv",
        headers={"Content-Disposition": f'attachment; filename="progress-{patient.code}.csv"'},
    )


@router.get(
    "/sessions/{session_id}/fhir",
    response_class=Response,
    responses={
        200: {
            "content": {"application/fhir+json": {"schema": {"type": "object"}}},
            "description": "a FHIR R4 Bundle (collection): one Observation per measure, UCUM "
            "units, the subject the patient's pseudonym code",
        },
        **errors(401, 403, 404, 409, 422),
    },
    summary="The session's measures as a FHIR R4 Observation bundle",
)
def session_fhir(session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> Response:
    row = session_for(ctx, db, p, session_id)
    patient = db.get(Patient, row.patient_id)
    if patient is None:
        raise not_found("session")
    require_recording(db, row.id)
    outcome, _cached = outcome_for(ctx.db, row)
    bundle = fhir_bundle(session_summary(outcome, row, patient, _exercise_names(db, row.id)))
    audit.record_now(
        ctx.db,
        p,
        action="outcomes.export",
        patient_id=patient.id,
        target=f"session {row.id} fhir",
    )
    return Response(
        content=json.dumps(bundle),
        media_type="application/fhir+json",
        headers={"Content-Disposition": f'attachment; filename="session-{row.id}.fhir.json"'},
    )
