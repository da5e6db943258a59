"""Exercises of a running session: start, stop, list (layer: backend app).

The service validates an exercise by building it against the patient's workspace
(:mod:`backend.app.exercise_runs`) and sends it to the control process, which builds it again
and runs it on the active prescription; it is stored only once the control process accepted
it. See :mod:`backend.app.sessions` for how a run ends.
"""

from __future__ import annotations

import uuid

from fastapi import APIRouter, HTTPException, status
from sqlalchemy import select

from backend.app.access import not_found, session_for
from backend.app.api.convert import exercise_public
from backend.app.db.models import ExerciseRun, Patient, Prescription, SessionState
from backend.app.deps import Clinical, CtxDep, ReadDb, TherapistControl
from backend.app.exercise_runs import (
    build_exercise,
    endpoint_m,
    spec_from_request,
    virtual_patient_from_request,
    workspace_check,
)
from backend.app.schemas.common import errors
from backend.app.schemas.exercises import ExerciseCreate, ExerciseOut
from backend.exercises import ExerciseError, exercise_geometry

router = APIRouter(tags=["exercises"])


def _unprocessable(message: str) -> HTTPException:
    return HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=message)


@router.post(
    "/sessions/{session_id}/exercise",
    response_model=ExerciseOut,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 404, 409, 422, 503),
    summary="Start an exercise in the running session (the lease holder)",
)
def start_exercise(
    session_id: uuid.UUID, body: ExerciseCreate, p: TherapistControl, ctx: CtxDep, db: ReadDb
) -> ExerciseOut:
    """Runs an exercise on the session's active prescription: the spring's reference point
    moves (and, assist-as-needed, its stiffness softens as the patient succeeds) as the control
    process's exercise runner commands. ``centre_m`` null: the endpoint of the prescription's
    reference pose. 409: the session is not running, another client holds its lease, an
    exercise is running, or the control process refused it (its reason). 422: bad parameters,
    a target or path outside the patient's workspace, or a virtual patient on the real arm.
    Nothing is stored unless the control process started it."""
    row = session_for(ctx, db, p, session_id, write=True)
    if row.state is not SessionState.RUNNING:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            detail=f"the session is {row.state}: an exercise needs a running session",
        )
    if body.virtual_patient is not None and not ctx.robot.simulated:
        raise _unprocessable("a virtual patient can only perform exercises on the simulated arm")
    patient = db.get(Patient, row.patient_id)
    rx = db.get(Prescription, row.prescription_id)
    if patient is None or rx is None:
        raise not_found("session")
    q0_rad = (float(rx.request["q_rad"][0]), float(rx.request["q_rad"][1]))
    centre_m = (
        (body.centre_m[0], body.centre_m[1])
        if body.centre_m is not None
        else endpoint_m(ctx.settings, q0_rad)
    )
    try:
        spec = spec_from_request(body, centre_m)
        exercise = build_exercise(spec, workspace_check(ctx.settings, patient, q0_rad))
        virtual_patient = virtual_patient_from_request(body.virtual_patient)
    except (ExerciseError, ValueError) as exc:
        raise _unprocessable(f"the exercise cannot run: {exc}") from exc
    run = ctx.sessions.start_exercise(
        row.id,
        holder=p.credential_id,
        user_id=p.user_id,
        actor=p.username,
        spec=spec,
        geometry=exercise_geometry(exercise),
        virtual_patient=virtual_patient,
    )
    db.expire_all()
    return exercise_public(ctx, db, run)


@router.post(
    "/sessions/{session_id}/exercise/stop",
    response_model=ExerciseOut,
    responses=errors(401, 403, 404, 409, 422, 503),
    summary="Stop the running exercise (the spring glides back to the reference point)",
)
def stop_exercise(
    session_id: uuid.UUID, p: TherapistControl, ctx: CtxDep, db: ReadDb
) -> ExerciseOut:
    """Ends the running exercise; the answer is its closed run (end reason "stopped by
    <user>"). The arm's spring then glides back to the prescription's reference point at
    5 cm/s and the prescription runs again (the next exercise may start at once). 409: no
    exercise is running, or another client holds the session's lease."""
    row = session_for(ctx, db, p, session_id, write=True)
    run = ctx.sessions.stop_exercise(
        row.id, holder=p.credential_id, user_id=p.user_id, actor=p.username
    )
    db.expire_all()
    return exercise_public(ctx, db, run)


@router.get(
    "/sessions/{session_id}/exercises",
    response_model=list[ExerciseOut],
    responses=errors(401, 403, 404, 422),
    summary="The session's exercise runs (the running one with its live status)",
)
def list_exercises(
    session_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> list[ExerciseOut]:
    row = session_for(ctx, db, p, session_id)
    runs = db.scalars(
        select(ExerciseRun)
        .where(ExerciseRun.session_id == row.id)
        .order_by(ExerciseRun.started_at, ExerciseRun.t_started_monotonic_s)
    )
    return [exercise_public(ctx, db, r) for r in runs]
