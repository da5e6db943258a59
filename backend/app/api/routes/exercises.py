"""Exercises of a running session: start, stop, list (layer: backend app).

The service validates an exercise by building it against the patient's workspace
(:mod:`backend.app.exercise_runs`) and sends it to the control process, which builds it again
and runs it on the active prescription; it is stored only once the control process accepted
it. See :mod:`backend.app.sessions` for how a run ends.
"""

from __future__ import annotations

import uuid

from fastapi import APIRouter, status
from sqlalchemy import select

from backend.app.access import session_for
from backend.app.api.convert import exercise_public
from backend.app.db.models import ExerciseRun
from backend.app.deps import Clinical, CtxDep, ReadDb, TherapistControl
from backend.app.schemas.common import errors
from backend.app.schemas.exercises import ExerciseCreate, ExerciseOut
from backend.app.services.exercises import start_exercise_run

router = APIRouter(tags=["exercises"])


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
    run = start_exercise_run(ctx, db, p, session_id, body)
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
