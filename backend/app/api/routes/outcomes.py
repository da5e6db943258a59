"""Outcome measures of a session, a patient's progress, and their CSV / FHIR export (layer:
backend app). Read-only: therapists (their own patients) and researchers (pseudonymised: the
FHIR subject and the CSV carry the patient's code, never a name).

Values are in the display units of ``backend.outcomes.MEASURE_INFO`` (the workspace area in
cm², everything else SI); every name carries its unit.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass, field
from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.access import not_found, patient_for, session_for
from backend.app.context import AppContext
from backend.app.db.models import (
    ExerciseRun,
    Patient,
    SessionOutcome,
    SessionState,
    TherapySession,
)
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
from backend.exercises import ExerciseError, ExerciseKind, ExerciseMode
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


MIN_MOVEMENTS = 2
"""Fewest measured movements of a session counted in progress by default (a reach out and
back; a traced lap is one movement, so a session with a trace needs one): the measures of a
single reach say little (a session stopped at once)."""


@dataclass(frozen=True, slots=True)
class ProgressFilter:
    """Which ended sessions progress counts: those with an exercise of ``kind`` and one in
    ``mode`` (None: any), and, unless ``include_short``, not aborted and with at least
    :data:`MIN_MOVEMENTS` movements."""

    kind: ExerciseKind | None = None
    mode: ExerciseMode | None = None
    include_short: bool = False


@dataclass(slots=True)
class Counted:
    """The sessions progress counts, their exercises, and the ones it left out (and why)."""

    summaries: list[SessionSummary] = field(default_factory=list)
    outcomes: list[SessionOutcome] = field(default_factory=list)
    exercises: dict[str, tuple[list[str], list[str]]] = field(default_factory=dict)
    excluded: list[dict[str, Any]] = field(default_factory=list)


def _runs(db: Session, session_id: uuid.UUID) -> tuple[list[str], list[str]]:
    """The kinds and modes of a session's exercise runs, each once, in order."""
    kinds: list[str] = []
    modes: list[str] = []
    for run in db.scalars(select(ExerciseRun).where(ExerciseRun.session_id == session_id)):
        spec = run.spec or {}
        for seen, value in ((kinds, spec.get("kind")), (modes, spec.get("mode"))):
            if isinstance(value, str) and value not in seen:
                seen.append(value)
    return kinds, modes


def _summaries(
    ctx: AppContext, db: Session, patient: Patient, f: ProgressFilter | None = None
) -> Counted:
    """The ended sessions of the patient that have measures (computed now where missing) and
    pass ``f`` (default: none aborted or very short)."""
    f = f or ProgressFilter()
    out = Counted()
    rows = db.scalars(
        select(TherapySession)
        .where(TherapySession.patient_id == patient.id, TherapySession.state.in_(ENDED))
        .order_by(TherapySession.created_at)
    ).all()
    for row in rows:
        outcome = db.get(SessionOutcome, row.id) or store_outcome(ctx.db, row.id)
        if outcome is None:
            continue
        kinds, modes = _runs(db, row.id)
        if (f.kind is not None and f.kind.value not in kinds) or (
            f.mode is not None and f.mode.value not in modes
        ):
            continue
        n_moves = len(outcome.movements or [])
        reason = None
        if row.state is SessionState.ABORTED:
            reason = "aborted"
        elif n_moves < (1 if ExerciseKind.TRACE.value in kinds else MIN_MOVEMENTS):
            reason = f"only {n_moves} movement{'' if n_moves == 1 else 's'}"
        if reason is not None and not f.include_short:
            out.excluded.append(
                {"session_id": row.id, "started_at": row.started_at, "reason": reason}
            )
            continue
        summary = session_summary(outcome, row, patient, _exercise_names(db, row.id))
        out.summaries.append(summary)
        out.outcomes.append(outcome)
        out.exercises[summary.session_id] = (kinds, modes)
    return out


def _filter(
    kind: ExerciseKind | None, mode: ExerciseMode | None, include_short: bool
) -> ProgressFilter:
    return ProgressFilter(kind=kind, mode=mode, include_short=include_short)


KindQuery = Annotated[
    ExerciseKind | None, Query(description="only sessions with an exercise of this kind")
]
ModeQuery = Annotated[
    ExerciseMode | None, Query(description="only sessions with an exercise in this mode")
]
ShortQuery = Annotated[
    bool,
    Query(description=f"also aborted sessions and those with fewer than {MIN_MOVEMENTS} movements"),
]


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
def patient_progress(
    patient_id: uuid.UUID,
    p: Clinical,
    ctx: CtxDep,
    db: ReadDb,
    kind: KindQuery = None,
    mode: ModeQuery = None,
    include_short: ShortQuery = False,
) -> ProgressOut:
    """One entry per counted session with measures, in time order, and a trend (least-squares
    slope per session, with its 95 % interval) per measure with the assistance trends beside
    it: ``gain_with_more_help`` flags an improvement that came with rising assistance. A
    trend is named (``label``) by ``trend_method``. Aborted and very short sessions are left
    out unless ``include_short`` (``excluded`` lists them with the reason)."""
    patient = patient_for(ctx, db, p, patient_id)
    c = _summaries(ctx, db, patient, _filter(kind, mode, include_short))
    out = progress_json(patient.id, c.summaries, c.outcomes, progress(c.summaries))
    for row in out["sessions"]:
        row["exercise_kinds"], row["exercise_modes"] = c.exercises[row["session_id"]]
    out["excluded"] = c.excluded
    out["filters"] = {
        "kind": kind,
        "mode": mode,
        "include_short": include_short,
        "min_movements": MIN_MOVEMENTS,
    }
    return ProgressOut.model_validate(out)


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
def patient_progress_csv(
    patient_id: uuid.UUID,
    p: Clinical,
    ctx: CtxDep,
    db: ReadDb,
    kind: KindQuery = None,
    mode: ModeQuery = None,
    include_short: ShortQuery = False,
) -> Response:
    """The sessions the progress view counts with the same filters."""
    patient = patient_for(ctx, db, p, patient_id)
    summaries = _summaries(ctx, db, patient, _filter(kind, mode, include_short)).summaries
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
