"""Therapy plans: a patient's named lists of exercises with their doses per session, and the
"next in plan" start in a running session (layer: backend app; the progress rule is
:mod:`backend.app.plans`).

Therapists write their own patients' plans; researchers read them. Each change is audited and
bumps the plan's version; plans are archived, never deleted.
"""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, status
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.access import not_found, patient_for, session_for
from backend.app.api.convert import exercise_public
from backend.app.context import AppContext
from backend.app.db.models import ExerciseRun, TherapyPlan, utcnow
from backend.app.deps import Clinical, CtxDep, ReadDb, TherapistControl, TherapistWrite
from backend.app.exercise_runs import spec_from_request
from backend.app.plans import plan_progress, plan_public
from backend.app.principals import Principal
from backend.app.schemas.clinic import PlanIn, PlanNextIn, PlanOut, PlanProgressOut
from backend.app.schemas.common import errors
from backend.app.schemas.exercises import ExerciseOut
from backend.app.services.errors import InvalidInputError
from backend.app.services.exercises import start_exercise_run
from backend.exercises import ExerciseError

router = APIRouter(tags=["plans"])


def _items(body: PlanIn) -> list[dict[str, object]]:
    """The stored items; each exercise's parameters are checked as a start would check them
    (the workspace is checked when a block starts: it depends on the session's prescription)."""
    out: list[dict[str, object]] = []
    for i, item in enumerate(body.items):
        try:
            spec_from_request(item.exercise, (0.0, 0.3))
        except (ExerciseError, ValueError) as exc:
            raise InvalidInputError(f"exercise {i + 1} of the plan cannot run: {exc}") from exc
        out.append({"exercise": item.exercise.model_dump(mode="json"), "blocks": item.blocks})
    return out


def _plan_for(
    ctx: AppContext, db: Session, p: Principal, plan_id: uuid.UUID, *, write: bool = False
) -> TherapyPlan:
    plan = db.get(TherapyPlan, plan_id)
    if plan is None:
        raise not_found("plan")
    patient_for(ctx, db, p, plan.patient_id, write=write)
    return plan


@router.get(
    "/patients/{patient_id}/plans",
    response_model=list[PlanOut],
    responses=errors(401, 403, 404, 422),
    summary="A patient's therapy plans (newest first; archived ones with archived=true)",
)
def list_plans(patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb) -> list[PlanOut]:
    patient = patient_for(ctx, db, p, patient_id)
    rows = db.scalars(
        select(TherapyPlan)
        .where(TherapyPlan.patient_id == patient.id)
        .order_by(TherapyPlan.archived, TherapyPlan.updated_at.desc())
    )
    return [plan_public(db, r) for r in rows]


@router.post(
    "/patients/{patient_id}/plans",
    response_model=PlanOut,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 404, 422),
    summary="Save a new therapy plan for the patient",
)
def create_plan(patient_id: uuid.UUID, body: PlanIn, p: TherapistWrite, ctx: CtxDep) -> PlanOut:
    items = _items(body)
    with ctx.db.writer() as s:
        patient = patient_for(ctx, s, p, patient_id, write=True)
        plan = TherapyPlan(
            patient_id=patient.id, name=body.name, version=1, items=items, created_by=p.user_id
        )
        s.add(plan)
        s.flush()
        audit.record_by(
            s,
            p,
            action="plan.create",
            patient_id=patient.id,
            target=f"plan {plan.id}",
            to_value={"version": 1, "items": len(items)},
        )
        return plan_public(s, plan)


@router.put(
    "/plans/{plan_id}",
    response_model=PlanOut,
    responses=errors(401, 403, 404, 422),
    summary="Change a therapy plan (a new version; progress counts the new version's blocks)",
)
def update_plan(plan_id: uuid.UUID, body: PlanIn, p: TherapistWrite, ctx: CtxDep) -> PlanOut:
    items = _items(body)
    with ctx.db.writer() as s:
        plan = _plan_for(ctx, s, p, plan_id, write=True)
        before = {"version": plan.version, "items": len(plan.items)}
        plan.name, plan.items, plan.version = body.name, items, plan.version + 1
        plan.archived, plan.updated_at = False, utcnow()
        audit.record_by(
            s,
            p,
            action="plan.update",
            patient_id=plan.patient_id,
            target=f"plan {plan.id}",
            from_value=before,
            to_value={"version": plan.version, "items": len(items)},
        )
        s.flush()
        return plan_public(s, plan)


@router.post(
    "/plans/{plan_id}/archive",
    response_model=PlanOut,
    responses=errors(401, 403, 404, 422),
    summary="Archive a therapy plan (kept with its history; no longer offered in sessions)",
)
def archive_plan(plan_id: uuid.UUID, p: TherapistWrite, ctx: CtxDep) -> PlanOut:
    with ctx.db.writer() as s:
        plan = _plan_for(ctx, s, p, plan_id, write=True)
        if not plan.archived:
            plan.archived, plan.updated_at = True, utcnow()
            audit.record_by(
                s,
                p,
                action="plan.archive",
                patient_id=plan.patient_id,
                target=f"plan {plan.id}",
                to_value={"version": plan.version},
            )
        s.flush()
        return plan_public(s, plan)


def _session_plan(
    ctx: AppContext, db: Session, p: Principal, session_id: uuid.UUID, plan_id: uuid.UUID | None
) -> tuple[TherapyPlan | None, uuid.UUID]:
    row = session_for(ctx, db, p, session_id)
    if plan_id is not None:
        plan = db.get(TherapyPlan, plan_id)
        if plan is None or plan.patient_id != row.patient_id:
            raise not_found("plan")
        return plan, row.id
    plan = db.scalars(
        select(TherapyPlan)
        .where(TherapyPlan.patient_id == row.patient_id, TherapyPlan.archived.is_(False))
        .order_by(TherapyPlan.updated_at.desc())
        .limit(1)
    ).first()
    return plan, row.id


@router.get(
    "/sessions/{session_id}/plan",
    response_model=PlanProgressOut | None,
    responses=errors(401, 403, 404, 422),
    summary="Progress through a therapy plan in this session and overall (null: no plan)",
)
def session_plan(
    session_id: uuid.UUID,
    p: Clinical,
    ctx: CtxDep,
    db: ReadDb,
    plan_id: Annotated[uuid.UUID | None, Query(description="null: the newest active plan")] = None,
) -> PlanProgressOut | None:
    """Per item: the blocks asked for per session, those completed in this session and in
    all sessions, whether one runs now; the next item; the sessions that completed the plan.
    A block counts when its run ended with all its trials (free exploration: its duration)."""
    plan, sid = _session_plan(ctx, db, p, session_id, plan_id)
    if plan is None:
        return None
    session = session_for(ctx, db, p, sid)
    return plan_progress(db, plan, session)


@router.post(
    "/sessions/{session_id}/plan/next",
    response_model=ExerciseOut,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 404, 409, 422, 503),
    summary="Start the next block of a therapy plan in the running session",
)
def start_next(
    session_id: uuid.UUID, body: PlanNextIn, p: TherapistControl, ctx: CtxDep, db: ReadDb
) -> ExerciseOut:
    """Runs the exercise of the plan's next item (or of ``item``) exactly as saved, as
    ``POST /sessions/{id}/exercise`` would (the same checks and answers), and marks the run
    as that item's block. 409 when the plan is archived or every block is done (name an
    ``item`` to run one more)."""
    plan, sid = _session_plan(ctx, db, p, session_id, body.plan_id)
    if plan is None:
        raise not_found("plan")
    if plan.archived:
        raise HTTPException(status.HTTP_409_CONFLICT, detail="this plan is archived")
    session = session_for(ctx, db, p, sid, write=True)
    progress = plan_progress(db, plan, session)
    index = progress.next_item if body.item is None else body.item
    if index is None:
        raise HTTPException(
            status.HTTP_409_CONFLICT, detail="every block of this plan is done in this session"
        )
    if index >= len(progress.plan.items):
        raise InvalidInputError(f"the plan has {len(progress.plan.items)} exercises")
    exercise = progress.plan.items[index].exercise.model_copy(
        update={"virtual_patient": body.virtual_patient}
    )
    run = start_exercise_run(ctx, db, p, sid, exercise)
    with ctx.db.writer() as s:
        stored = s.get(ExerciseRun, run.id)
        if stored is not None:
            stored.plan_id, stored.plan_version, stored.plan_item = plan.id, plan.version, index
            audit.record_by(
                s,
                p,
                action="plan.block",
                patient_id=plan.patient_id,
                target=f"exercise {run.id}",
                to_value={"plan": str(plan.id), "version": plan.version, "item": index},
            )
    db.expire_all()
    fresh = db.get(ExerciseRun, run.id)
    return exercise_public(ctx, db, fresh if fresh is not None else run)
