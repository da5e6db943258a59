"""A session's therapy dose from its recording and exercise runs, stored once it has ended, and a
patient's dose per session, exercise kind and week (layer: backend app; the rule itself is
``backend.outcomes.dose``).

Each recorded exercise row belongs to the latest run started before it (as for the measures,
``backend.app.outcome_measures.exercise_rows``). A run's repetitions are the trials the
control process ended (``ExerciseRun.trials_ended``), or, for free exploration, the movements
segmented in its rows. Weeks are ISO weeks (Monday first) of the session's start in UTC.
"""

from __future__ import annotations

import datetime as dt
import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.db import Database
from backend.app.db.models import ExerciseRun, SessionDose, TherapySession, utcnow
from backend.app.outcome_measures import ENDED, NoMovementError, exercise_rows
from backend.exercises import ExerciseKind
from backend.outcomes.dose import DOSE_V1, Dose, dose_by_kind, dose_by_week, run_dose

__all__ = [
    "METHOD",
    "compute_dose_runs",
    "dose_for",
    "dose_json",
    "in_range",
    "method_json",
    "patient_dose_json",
    "run_doses",
    "session_day",
    "weeks_json",
]

METHOD = (
    "Repetitions: the trials the robot ended (one reach, or one lap of a path); in free "
    "exploration the movements found in the recording. Moving time: hand speed at least "
    f"{DOSE_V1.moving_speed_m_per_s * 100:g} cm/s (positions smoothed at "
    f"{DOSE_V1.position_cutoff_hz:g} Hz). Assisted time: the robot's reference was leading "
    "the hand (passive guidance or assist-as-needed help). Weeks start on Monday (UTC)."
)


def _runs(db: Session, session_id: uuid.UUID) -> list[ExerciseRun]:
    return list(
        db.scalars(
            select(ExerciseRun)
            .where(ExerciseRun.session_id == session_id)
            .order_by(ExerciseRun.t_started_monotonic_s)
        )
    )


def compute_dose_runs(db: Session, session_id: uuid.UUID) -> list[dict[str, Any]]:
    """One JSON-ready entry per exercise run of the session: its id, kind, mode, plan item and
    dose (:class:`Dose` fields, SI)."""
    runs = _runs(db, session_id)
    if not runs:
        return []
    t_starts = np.array([r.t_started_monotonic_s for r in runs], dtype=np.float64)
    try:
        rows = exercise_rows(db, session_id, t_starts)
    except NoMovementError:
        rows = None
    out: list[dict[str, Any]] = []
    for i, run in enumerate(runs):
        kind = str(run.spec.get("kind", "exercise"))
        free = kind == ExerciseKind.FREE.value
        repetitions = None if free else run.trials_ended
        if rows is None:
            dose = Dose(runs=1, repetitions=repetitions or 0)
        else:
            mine = rows.run_index == i
            dose = run_dose(
                rows.t_s[mine], rows.p_m[mine], rows.assisted[mine], repetitions=repetitions
            )
        out.append(
            {
                "run_id": str(run.id),
                "kind": kind,
                "mode": str(run.spec.get("mode", "")),
                "plan_id": None if run.plan_id is None else str(run.plan_id),
                "plan_version": run.plan_version,
                "plan_item": run.plan_item,
                **dose.as_dict(),
            }
        )
    return out


def dose_for(database: Database, row: TherapySession) -> tuple[list[dict[str, Any]], bool]:
    """The session's per-run doses: stored (ended sessions, computed once) or computed now.
    Returns ``(runs, cached)``."""
    with database.reader() as s:
        stored = s.get(SessionDose, row.id)
        if stored is not None and stored.dose_version == DOSE_V1.version:
            return stored.runs, True
        runs = compute_dose_runs(s, row.id)
    if row.state not in ENDED:
        return runs, False
    with database.writer() as s:
        existing = s.get(SessionDose, row.id)
        if existing is None:
            s.add(
                SessionDose(
                    session_id=row.id,
                    computed_at=utcnow(),
                    dose_version=DOSE_V1.version,
                    runs=runs,
                )
            )
        else:
            existing.runs, existing.dose_version = runs, DOSE_V1.version
            existing.computed_at = utcnow()
    return runs, False


def run_doses(runs: Sequence[dict[str, Any]]) -> list[tuple[str, Dose]]:
    """``(kind, dose)`` of stored per-run entries."""
    return [
        (
            str(r["kind"]),
            Dose(
                runs=int(r["runs"]),
                repetitions=int(r["repetitions"]),
                exercise_time_s=float(r["exercise_time_s"]),
                active_time_s=float(r["active_time_s"]),
                assisted_time_s=float(r["assisted_time_s"]),
            ),
        )
        for r in runs
    ]


def _total(pairs: Sequence[tuple[str, Dose]]) -> Dose:
    total = Dose()
    for _kind, d in pairs:
        total = total + d
    return total


def dose_json(runs: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A session's (or any set of runs') dose: the total, per exercise kind, and the runs."""
    pairs = run_doses(runs)
    return {
        "total": _total(pairs).as_dict(),
        "by_kind": [{"kind": k, **d.as_dict()} for k, d in dose_by_kind(pairs).items()],
        "runs": list(runs),
    }


def session_day(row: TherapySession) -> dt.date:
    """The session's day (UTC) for the weekly sums: when it started, else when it was made."""
    return (row.started_at or row.created_at).astimezone(dt.UTC).date()


def weeks_json(
    sessions: Sequence[tuple[dt.date, Sequence[dict[str, Any]]]],
) -> list[dict[str, Any]]:
    """Per ISO week: its Monday, the number of sessions and their summed dose."""
    per_session = [(day, _total(run_doses(runs))) for day, runs in sessions]
    return [
        {"week_start": monday.isoformat(), "sessions": n, **dose.as_dict()}
        for monday, n, dose in dose_by_week(per_session)
    ]


def in_range(row: TherapySession, date_from: dt.date | None, date_to: dt.date | None) -> bool:
    """Whether the session's day lies in the inclusive range (None: open)."""
    day = session_day(row)
    return (date_from is None or day >= date_from) and (date_to is None or day <= date_to)


def patient_dose_json(
    database: Database,
    db: Session,
    patient_id: uuid.UUID,
    date_from: dt.date | None,
    date_to: dt.date | None,
) -> dict[str, Any]:
    """The patient's dose over their ended sessions in the range: total, per kind, per week and
    per session (display-ready JSON, SI)."""
    rows = db.scalars(
        select(TherapySession)
        .where(TherapySession.patient_id == patient_id, TherapySession.state.in_(ENDED))
        .order_by(TherapySession.created_at)
    ).all()
    sessions: list[dict[str, Any]] = []
    all_runs: list[dict[str, Any]] = []
    per_day: list[tuple[dt.date, Sequence[dict[str, Any]]]] = []
    for row in rows:
        if not in_range(row, date_from, date_to):
            continue
        runs, _cached = dose_for(database, row)
        d = dose_json(runs)
        sessions.append(
            {
                "session_id": row.id,
                "started_at": row.started_at or row.created_at,
                "state": row.state.value,
                "total": d["total"],
                "by_kind": d["by_kind"],
            }
        )
        all_runs.extend(runs)
        per_day.append((session_day(row), runs))
    total = dose_json(all_runs)
    return {
        "patient_id": patient_id,
        "date_from": date_from,
        "date_to": date_to,
        "total": total["total"],
        "by_kind": total["by_kind"],
        "by_week": weeks_json(per_day),
        "sessions": sessions,
        **method_json(),
    }


def method_json() -> dict[str, Any]:
    """The dose rule's version, its moving threshold and its statement."""
    return {
        "dose_version": DOSE_V1.version,
        "method": METHOD,
        "moving_speed_m_per_s": DOSE_V1.moving_speed_m_per_s,
    }
