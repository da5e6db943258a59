"""Therapy plans: their public form, a therapist's wording of each item, and the progress
through a plan in a session and overall (layer: backend app).

A plan's dose is per session: item *i* asks for ``blocks`` runs of its exercise in each
session. A run counts as a completed block of item *i* when it was started from that item of
the plan's current version ("next in plan" tags it: ``ExerciseRun.plan_id`` /
``plan_version`` / ``plan_item``) and it ended with all its trials ended or, free
exploration (no trials), after its whole duration (2 % slack for the clock). A stopped block
does not count. The next item is the first one with blocks left in the session.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from dataclasses import dataclass

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.db.models import ExerciseRun, TherapyPlan, TherapySession, User
from backend.app.schemas.clinic import PlanItemOut, PlanItemProgress, PlanOut, PlanProgressOut
from backend.app.schemas.exercises import ExerciseCreate

__all__ = ["block_done", "item_text", "plan_progress", "plan_public"]

_MODE = {"passive": "passive", "assist_as_needed": "assist-as-needed", "active": "active"}
_PATH = {"line": "line", "circle": "circle", "figure_eight": "figure eight"}


def _cm(x_m: float) -> str:
    return f"{x_m * 100:.3g} cm"


def _times(n: int) -> str:
    return "once" if n == 1 else f"{n} times"


def item_text(ex: ExerciseCreate) -> str:
    """The exercise in a therapist's words, with units: e.g. "Reach to 5 targets 6 cm away,
    each once, assist-as-needed, help 20–100 %"."""
    if ex.kind == "reach":
        what = (
            f"Reach to {ex.n_targets} target{'s' if ex.n_targets != 1 else ''} "
            f"{_cm(ex.distance_m)} away, each {_times(ex.repetitions)}"
        )
    elif ex.kind == "trace":
        what = (
            f"Trace a {_PATH[ex.path]} of {_cm(ex.size_m)} at {ex.speed_m_per_s * 100:.3g} cm/s, "
            f"{ex.laps} lap{'s' if ex.laps != 1 else ''}"
        )
    else:
        what = f"Free exploration for {ex.duration_s:g} s"
    a = ex.assistance
    help_text = f"help {a.k_scale_min * 100:.0f}–{a.k_scale_max * 100:.0f} %"
    return f"{what}, {_MODE[ex.mode]}, {help_text}"


def plan_public(db: Session, plan: TherapyPlan) -> PlanOut:
    author = db.get(User, plan.created_by)
    items = []
    for i, raw in enumerate(plan.items):
        ex = ExerciseCreate.model_validate(raw["exercise"])
        items.append(
            PlanItemOut(index=i, exercise=ex, blocks=int(raw["blocks"]), description=item_text(ex))
        )
    return PlanOut(
        id=plan.id,
        patient_id=plan.patient_id,
        name=plan.name,
        version=plan.version,
        archived=plan.archived,
        items=items,
        created_by=None if author is None else author.username,
        created_at=plan.created_at,
        updated_at=plan.updated_at,
    )


def block_done(run: ExerciseRun) -> bool:
    """Whether the run completed its block (module docstring)."""
    if run.ended_at is None:
        return False
    n_trials = int(run.geometry.get("n_trials", 0))
    if n_trials > 0:
        return run.trials_ended >= n_trials
    duration_s = float(run.geometry.get("duration_s", 0.0))
    return (run.ended_at - run.started_at).total_seconds() >= 0.98 * duration_s


@dataclass(frozen=True, slots=True)
class _Counts:
    in_session: list[int]
    overall: list[int]
    running: list[bool]
    sessions_completed: int


def _counts(db: Session, plan: TherapyPlan, session_id: uuid.UUID) -> _Counts:
    n = len(plan.items)
    blocks = [int(it["blocks"]) for it in plan.items]
    runs = db.scalars(
        select(ExerciseRun).where(
            ExerciseRun.plan_id == plan.id, ExerciseRun.plan_version == plan.version
        )
    ).all()
    in_session, overall, running = [0] * n, [0] * n, [False] * n
    per_session: dict[uuid.UUID, list[int]] = {}
    for run in runs:
        i = run.plan_item
        if i is None or not 0 <= i < n:
            continue
        if run.ended_at is None and run.session_id == session_id:
            running[i] = True
        if not block_done(run):
            continue
        overall[i] += 1
        per_session.setdefault(run.session_id, [0] * n)[i] += 1
        if run.session_id == session_id:
            in_session[i] += 1
    completed = sum(
        1 for done in per_session.values() if all(d >= b for d, b in zip(done, blocks, strict=True))
    )
    return _Counts(in_session, overall, running, completed)


def plan_progress(db: Session, plan: TherapyPlan, session: TherapySession) -> PlanProgressOut:
    """Where the session is in the plan, and how far the patient got overall."""
    public = plan_public(db, plan)
    c = _counts(db, plan, session.id)
    items = [
        PlanItemProgress(
            index=it.index,
            description=it.description,
            blocks=it.blocks,
            done_in_session=c.in_session[it.index],
            done_overall=c.overall[it.index],
            running=c.running[it.index],
        )
        for it in public.items
    ]
    return PlanProgressOut(
        plan=public,
        items=items,
        next_item=next_item(items),
        sessions_completed=c.sessions_completed,
    )


def next_item(items: Sequence[PlanItemProgress]) -> int | None:
    """The first item with blocks left in the session, or None when the plan is done."""
    for it in items:
        if it.done_in_session < it.blocks:
            return it.index
    return None
