"""A session's outcome measures from its recording, stored once it has ended, and the patient's
progress over sessions (layer: backend app; the measures themselves are ``backend.outcomes``).

From the black box to measures:

* rows of exercise time only: the exercise columns are set (``p_ref_m`` finite); each row
  belongs to the latest exercise run started before it (``ExerciseRun.t_started_monotonic_s``);
* trials: runs of one ``trial_index`` >= 0 within one exercise run; the target appeared at the
  run's first sample, where ``p_cue_m`` shows it (reach). A traced lap's target is the end of
  its path and the path (rebuilt from the stored spec) is the reference for the deviation;
* movements per trial (``backend.outcomes.session_measures``), or segmented movements when no
  run has trials (free exploration);
* ``mean_k_scale``: the time-mean of the commanded stiffness scale over the exercise rows.

Stored in SI (``SessionOutcome``); :func:`measures_json` converts to the display units of
``backend.outcomes.MEASURE_INFO`` at the edge.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.db import Database
from backend.app.db.models import (
    ExerciseRun,
    Patient,
    RecordingChunk,
    SessionOutcome,
    SessionState,
    TherapySession,
    utcnow,
)
from backend.app.exercise_runs import spec_from_json
from backend.app.recording import decode_chunk
from backend.exercises import Exercise, ExerciseError, ExerciseKind
from backend.outcomes import (
    MEASURE_INFO,
    MIN_TREND_SESSIONS,
    TREND_METHOD,
    EndpointTrajectory,
    Measure,
    ProgressRow,
    SessionMeasures,
    SessionSummary,
    Trial,
    session_measures,
    to_edge,
)

__all__ = [
    "ExerciseRows",
    "NoMovementError",
    "compute_outcome",
    "exercise_rows",
    "measures_json",
    "outcome_for",
    "progress_json",
    "session_summary",
    "store_outcome",
]

_log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
ENDED = frozenset({SessionState.ENDED, SessionState.ABORTED})


class NoMovementError(Exception):
    """The recording has no exercise movement (yet): nothing to measure (409)."""


@dataclass(frozen=True, slots=True)
class ExerciseRows:
    """The exercise rows of a recording, float64 / bool columns (n,) or (n, 2)."""

    t_s: FloatArray
    p_m: FloatArray
    force_n: FloatArray
    p_cue_m: FloatArray
    k_scale: FloatArray
    assisted: NDArray[np.bool_]
    trial_index: NDArray[np.int64]
    run_index: NDArray[np.int64]


def exercise_rows(db: Session, session_id: uuid.UUID, t_starts_s: FloatArray) -> ExerciseRows:
    """Decode the session's chunks one at a time, keeping only the exercise rows' columns."""
    ids = db.scalars(
        select(RecordingChunk.id)
        .where(RecordingChunk.session_id == session_id)
        .order_by(RecordingChunk.seq)
    ).all()
    parts: dict[str, list[NDArray[Any]]] = {
        k: [] for k in ("t_s", "p_m", "force_n", "p_cue_m", "k_scale", "assisted", "trial_index")
    }
    for cid in ids:
        chunk = db.get(RecordingChunk, cid)
        if chunk is None:
            continue
        rows = decode_chunk(chunk.data, chunk.n_samples, chunk.codec)
        db.expunge(chunk)
        keep = np.isfinite(rows["p_ref_m"][:, 0])
        if not np.any(keep):
            continue
        r = rows[keep]
        parts["t_s"].append(r["t_monotonic_s"].astype(np.float64))
        parts["p_m"].append(r["p_m"].astype(np.float64))
        parts["force_n"].append(r["force_n"].astype(np.float64))
        parts["p_cue_m"].append(r["p_cue_m"].astype(np.float64))
        parts["k_scale"].append(r["k_scale"].astype(np.float64))
        parts["assisted"].append(r["assisted"].astype(np.bool_))
        parts["trial_index"].append(r["trial_index"].astype(np.int64))
    if not parts["t_s"]:
        raise NoMovementError("the recording has no exercise yet")
    cols = {k: np.concatenate(v) for k, v in parts.items()}
    t_s = cols["t_s"]
    # strictly increasing times with a finite hand position (a trajectory's invariant)
    previous = np.concatenate(([-np.inf], np.maximum.accumulate(t_s)[:-1]))
    ok = (t_s > previous) & np.all(np.isfinite(cols["p_m"]), axis=1)
    run_index = np.searchsorted(t_starts_s, t_s, side="right") - 1
    ok &= run_index >= 0
    return ExerciseRows(
        t_s=t_s[ok],
        p_m=cols["p_m"][ok],
        force_n=cols["force_n"][ok],
        p_cue_m=cols["p_cue_m"][ok],
        k_scale=cols["k_scale"][ok],
        assisted=cols["assisted"][ok],
        trial_index=cols["trial_index"][ok],
        run_index=run_index[ok].astype(np.int64),
    )


def _rebuilt(run: ExerciseRun) -> Exercise | None:
    """The run's exercise rebuilt from its stored spec (the workspace was checked at start)."""
    try:
        return spec_from_json(run.spec).build(lambda _x, _y: True)
    except (ExerciseError, KeyError, TypeError, ValueError):
        _log.warning("exercise %s: its stored spec no longer builds", run.id)
        return None


def _trials(rows: ExerciseRows, runs: Sequence[ExerciseRun]) -> list[Trial]:
    """One trial per run of equal trial_index >= 0 within one exercise run (module docstring)."""
    ti, ri = rows.trial_index, rows.run_index
    starts = np.flatnonzero(
        (ti >= 0) & np.concatenate(([True], (ti[1:] != ti[:-1]) | (ri[1:] != ri[:-1])))
    )
    exercises = [_rebuilt(r) for r in runs]
    trials: list[Trial] = []
    for i in starts:
        exercise = exercises[int(ri[i])]
        k = int(ti[i])
        leg = None if exercise is None or k >= len(exercise.legs) else exercise.legs[k]
        if exercise is not None and exercise.kind is ExerciseKind.TRACE and leg is not None:
            target = np.asarray(leg.p_target_m, dtype=np.float64)
            trials.append(Trial(float(rows.t_s[i]), target, leg.path.points_m.copy()))
            continue
        cue = rows.p_cue_m[i]
        if np.all(np.isfinite(cue)):
            target = cue.copy()
        elif leg is not None:
            target = np.asarray(leg.p_target_m, dtype=np.float64)
        else:
            continue
        trials.append(Trial(float(rows.t_s[i]), target))
    return trials


@dataclass(frozen=True, slots=True)
class Computed:
    """A session's measures and its assistance level."""

    measures: SessionMeasures
    mean_k_scale: float | None


def compute_outcome(db: Session, session_id: uuid.UUID) -> Computed:
    """The session's measures from its recording (``NoMovementError`` when there is none)."""
    runs = list(
        db.scalars(
            select(ExerciseRun)
            .where(ExerciseRun.session_id == session_id)
            .order_by(ExerciseRun.t_started_monotonic_s)
        )
    )
    if not runs:
        raise NoMovementError("no exercise was run in this session")
    t_starts = np.array([r.t_started_monotonic_s for r in runs], dtype=np.float64)
    rows = exercise_rows(db, session_id, t_starts)
    if rows.t_s.shape[0] < 3:
        raise NoMovementError("the recording has no exercise movement yet")
    force = rows.force_n if bool(np.all(np.isfinite(rows.force_n))) else None
    trajectory = EndpointTrajectory(
        t_s=rows.t_s, p_m=rows.p_m, force_n=force, assisted=rows.assisted
    )
    trials = _trials(rows, runs)
    measures = session_measures(trajectory, trials or None)
    if not measures.movements:
        raise NoMovementError("the recording has no exercise movement yet")
    k = rows.k_scale[np.isfinite(rows.k_scale)]
    return Computed(measures, float(np.mean(k)) if k.shape[0] else None)


def _finite_or_none(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_record(session_id: uuid.UUID, computed: Computed) -> SessionOutcome:
    """The stored form (SI) of computed measures."""
    m = computed.measures
    return SessionOutcome(
        session_id=session_id,
        computed_at=utcnow(),
        segmentation_version=m.segmentation_version,
        measures_version=m.measures_version,
        values={k.value: _finite_or_none(float(v)) for k, v in m.values().items()},
        movements=[
            {f.name: _finite_or_none(getattr(mm, f.name)) for f in dataclasses.fields(mm)}
            for mm in m.movements
        ],
        mean_k_scale=computed.mean_k_scale,
        assisted_share=m.assisted_share,
    )


def store_outcome(db: Database, session_id: uuid.UUID) -> SessionOutcome | None:
    """Compute and store the measures of an ended session (kept if already stored); None when
    the session has not ended or has no exercise movement."""
    with db.reader() as s:
        row = s.get(TherapySession, session_id)
        if row is None or row.state not in ENDED:
            return None
        stored = s.get(SessionOutcome, session_id)
        if stored is not None:
            return stored
        try:
            record = to_record(session_id, compute_outcome(s, session_id))
        except NoMovementError:
            return None
    with db.writer() as s:
        if s.get(TherapySession, session_id) is None:
            return None
        existing = s.get(SessionOutcome, session_id)
        if existing is not None:
            return existing
        s.add(record)
    return record


def outcome_for(db: Database, row: TherapySession) -> tuple[SessionOutcome, bool]:
    """The session's measures: stored (ended sessions, computed once) or computed now.

    Returns ``(outcome, cached)``. Raises ``NoMovementError``.
    """
    if row.state in ENDED:
        with db.reader() as s:
            stored = s.get(SessionOutcome, row.id)
        if stored is not None:
            return stored, True
        record = store_outcome(db, row.id)
        if record is None:
            raise NoMovementError("the recording has no exercise movement")
        return record, False
    with db.reader() as s:
        return to_record(row.id, compute_outcome(s, row.id)), False


# ------------------------------------------------------------------------------ the edge


def _edge(measure: Measure, value: Any) -> float | None:
    if value is None or not math.isfinite(float(value)):
        return None
    return to_edge(measure, float(value))


_BY_NAME = {m.value: m for m in Measure}


def _movement_json(mm: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in mm.items():
        measure = _BY_NAME.get(k)
        out[MEASURE_INFO[measure].edge_name if measure else k] = (
            _edge(measure, v) if measure else _finite_or_none(v)
        )
    return out


def measures_json(outcome: SessionOutcome, *, cached: bool) -> dict[str, Any]:
    """The public form (display units) of stored measures."""
    values = []
    for measure in Measure:
        if measure.value not in outcome.values:
            continue
        info = MEASURE_INFO[measure]
        values.append(
            {
                "measure": info.edge_name,
                "label": info.display,
                "value": _edge(measure, outcome.values[measure.value]),
                "unit": info.ucum,
            }
        )
    return {
        "session_id": outcome.session_id,
        "computed_at": outcome.computed_at,
        "segmentation_version": outcome.segmentation_version,
        "measures_version": outcome.measures_version,
        "values": values,
        "movements": [_movement_json(m) for m in outcome.movements],
        "mean_k_scale": outcome.mean_k_scale,
        "assisted_share": outcome.assisted_share,
        "cached": cached,
    }


def session_summary(
    outcome: SessionOutcome, row: TherapySession, patient: Patient, exercise: str = ""
) -> SessionSummary:
    """What progress and the FHIR export need of one session; the subject is the patient's
    pseudonym code (never a name)."""
    values = {
        Measure(k): float(v)
        for k, v in outcome.values.items()
        if k in _BY_NAME and v is not None and math.isfinite(float(v))
    }
    return SessionSummary(
        session_id=str(row.id),
        patient_id=patient.code,
        effective=row.started_at or row.created_at,
        values=values,
        mean_k_scale=outcome.mean_k_scale,
        exercise=exercise,
        method=(
            f"segmentation v{outcome.segmentation_version}, measures v{outcome.measures_version}"
        ),
    )


def _slope(measure: Measure, row: ProgressRow) -> float | None:
    return None if row.trend is None else to_edge(measure, row.trend.slope_per_session)


def progress_json(
    patient_id: uuid.UUID,
    summaries: Sequence[SessionSummary],
    outcomes: Sequence[SessionOutcome],
    rows: Sequence[ProgressRow],
) -> dict[str, Any]:
    """The public form of a patient's progress (display units)."""
    sessions = []
    for summary, outcome in sorted(
        zip(summaries, outcomes, strict=True), key=lambda so: so[0].effective
    ):
        sessions.append(
            {
                "session_id": summary.session_id,
                "started_at": summary.effective,
                "values": {
                    MEASURE_INFO[m].edge_name: to_edge(m, v) for m, v in summary.values.items()
                },
                "mean_k_scale": outcome.mean_k_scale,
                "assisted_share": outcome.assisted_share,
            }
        )
    trends = []
    for r in rows:
        info = MEASURE_INFO[r.measure]
        trends.append(
            {
                "measure": info.edge_name,
                "label": info.display,
                "unit": info.ucum,
                "slope_per_session": _slope(r.measure, r),
                "slope_ci95_per_session": (
                    None
                    if r.trend is None or r.trend.slope_ci95_per_session is None
                    else [to_edge(r.measure, v) for v in r.trend.slope_ci95_per_session]
                ),
                "trend_label": str(r.label),
                "n": r.trend.n_sessions if r.trend is not None else 1,
                "first": _edge(r.measure, r.first),
                "last": _edge(r.measure, r.last),
                "improving": r.improving,
                "assisted_share_slope_per_session": (
                    None
                    if r.assisted_share_trend is None
                    else r.assisted_share_trend.slope_per_session
                ),
                "mean_k_scale_slope_per_session": (
                    None if r.k_scale_trend is None else r.k_scale_trend.slope_per_session
                ),
                "gain_with_more_help": r.gain_with_more_help,
            }
        )
    return {
        "patient_id": patient_id,
        "sessions": sessions,
        "trends": trends,
        "trend_method": TREND_METHOD,
        "min_sessions_for_trend": MIN_TREND_SESSIONS,
    }
