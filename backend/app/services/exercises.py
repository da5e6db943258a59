"""Starting an exercise in a running session, shared by ``POST /api/sessions/{id}/exercise``
and the therapy plan's "next in plan" (layer: backend app, below the routes)."""

from __future__ import annotations

import uuid

import numpy as np
from sqlalchemy.orm import Session

from backend.app.access import not_found, session_for
from backend.app.context import AppContext
from backend.app.db.models import ExerciseRun, Patient, Prescription, SessionState
from backend.app.exercise_runs import (
    build_exercise,
    endpoint_m,
    spec_from_request,
    virtual_patient_from_request,
    workspace_check,
)
from backend.app.principals import Principal
from backend.app.schemas.exercises import ExerciseCreate
from backend.app.services.errors import InvalidInputError
from backend.app.services.workspace import latest_region
from backend.app.sessions import SessionConflictError
from backend.exercises import ExerciseError, exercise_geometry

__all__ = ["start_exercise_run"]


def start_exercise_run(
    ctx: AppContext, db: Session, p: Principal, session_id: uuid.UUID, body: ExerciseCreate
) -> ExerciseRun:
    """Validate ``body`` against the patient's workspace and run it. Nothing is stored unless
    the control process started it.

    Raises:
        SessionConflictError: not running, not the lease holder, or refused (409).
        InvalidInputError: bad parameters, outside the workspace, a virtual patient on the
            real arm (422).
    """
    row = session_for(ctx, db, p, session_id, write=True)
    if row.state is not SessionState.RUNNING:
        raise SessionConflictError(
            f"the session is {row.state}: an exercise needs a running session"
        )
    if body.virtual_patient is not None and not ctx.robot.simulated:
        raise InvalidInputError("a virtual patient can only perform exercises on the simulated arm")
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
        raise InvalidInputError(f"the exercise cannot run: {exc}") from exc
    geometry = exercise_geometry(exercise)
    region = latest_region(db, patient.id)
    if region is not None:
        # every point the spring's reference will pass (not the thinned drawing)
        targets = np.asarray(exercise.targets_m, dtype=np.float64).reshape(-1, 2)
        points = [np.asarray(leg.path.points_m, dtype=np.float64) for leg in exercise.legs]
        for what, pts in (
            ("a target", targets),
            ("the path", np.concatenate(points) if points else np.empty((0, 2))),
        ):
            why = region.first_refusal(what, pts.reshape(-1, 2))
            if why is not None:
                raise InvalidInputError(f"the exercise cannot run: {why}")
    return ctx.sessions.start_exercise(
        row.id,
        holder=p.credential_id,
        user_id=p.user_id,
        actor=p.username,
        spec=spec,
        geometry=geometry,
        virtual_patient=virtual_patient,
    )
