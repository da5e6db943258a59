"""Exercise-run bookkeeping: the open run of the session that holds the robot, and the
``ExerciseRun`` rows (layer: backend app).

Each exercise is an ``ExerciseRun`` row, written once the control process accepted it; the
row closes (ended_at, end_reason, the assistance level and trial counts) when the therapist
stops it, when the control process reports it finished or stopped, or when the session
pauses, ends or aborts. Exactly one closer gets the open run (:meth:`ExerciseRuns.take`);
one whose end did not happen gives it back (:meth:`ExerciseRuns.restore`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
import uuid
from dataclasses import dataclass
from typing import TYPE_CHECKING

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.db import Database
from backend.app.db.models import ExerciseRun, SessionEvent, SessionState, TherapySession, utcnow
from backend.app.exercise_runs import describe
from backend.app.robot import RobotEvent, RobotState
from backend.app.sessions.errors import SessionConflictError
from backend.app.sessions.writer import Writer
from backend.exercises import ExerciseSpec

if TYPE_CHECKING:
    from backend.control.messages import ExerciseStatus

__all__ = ["GRACE_S", "ExerciseRuns", "OpenRun", "note_status"]

_log = logging.getLogger(__name__)

GRACE_S = 1.0
"""An open exercise run whose exercise the snapshots no longer show for this long is closed."""


@dataclass
class OpenRun:
    """The open exercise run of the session that holds the robot (its latest status)."""

    exercise_id: uuid.UUID | None = None
    """The open run (None: none is running)."""
    exercise_t0_s: float = 0.0
    exercise_status: ExerciseStatus | None = None
    """The latest status the control process reported of the open run."""
    exercise_status_t_s: float = -math.inf
    """The snapshot time of ``exercise_status`` (an older snapshot never replaces it)."""
    exercise_end: tuple[str, float] | None = None
    """The control process reported the open run's end: (its message, when), not yet closed."""


def note_status(run: OpenRun, st: RobotState | None) -> None:
    """Keep the exercise status of ``st`` when it has one and is the newest seen (the pump
    and a request both read snapshots; the counts a run is closed with must be the last ones,
    not the pump's last look)."""
    if st is None or st.exercise is None or st.t_monotonic_s < run.exercise_status_t_s:
        return
    run.exercise_status, run.exercise_status_t_s = st.exercise, st.t_monotonic_s


class ExerciseRuns:
    """Opens, tracks and closes exercise runs (thread-safe: one lock for the open runs)."""

    def __init__(self, db: Database, writer: Writer) -> None:
        self._db = db
        self._writer = writer
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ the open run

    def opened(self, run: OpenRun, run_id: uuid.UUID, t_s: float) -> None:
        """``run_id`` (started at ``t_s``, monotonic) is now the open run."""
        with self._lock:
            run.exercise_id, run.exercise_t0_s, run.exercise_status = run_id, t_s, None
            run.exercise_status_t_s = t_s  # a snapshot from before the start is not its status
            run.exercise_end = None

    def take(self, run: OpenRun) -> uuid.UUID | None:
        """The open run's id, which the caller then closes (exactly one caller gets it)."""
        with self._lock:
            run_id, run.exercise_id = run.exercise_id, None
            return run_id

    def restore(self, run: OpenRun, run_id: uuid.UUID | None) -> None:
        """Give back a run taken by :meth:`take` whose end did not happen."""
        if run_id is not None:
            with self._lock:
                if run.exercise_id is None:
                    run.exercise_id = run_id

    @staticmethod
    def note_events(run: OpenRun, events: list[RobotEvent]) -> None:
        """Note the control process's report that the open run's exercise ended."""
        for e in events:
            if e.exercise is not None and e.exercise.ends:
                run.exercise_end = (e.message[:500], e.t_monotonic_s)

    def track(self, run: OpenRun, st: RobotState | None) -> None:
        """Keep the open run's latest status; close it once the control process reported its
        end (as soon as a snapshot at least as new as the event gives the final counts) or no
        longer runs it (a missed end event)."""
        if run.exercise_id is None or st is None:
            return
        note_status(run, st)
        end = run.exercise_end
        if end is not None:
            reason, t_event_s = end
            if st.t_monotonic_s >= t_event_s or time.monotonic() > t_event_s + GRACE_S:
                self._ended_by_control(run, reason)
        elif st.exercise is None and st.t_monotonic_s > run.exercise_t0_s + GRACE_S:
            self._ended_by_control(run, "ended by the control process")

    def _ended_by_control(self, run: OpenRun, reason: str) -> None:
        """Close the open run (in the writer thread) with the latest status."""
        run_id = self.take(run)
        run.exercise_end = None
        if run_id is None:
            return
        status = run.exercise_status
        self._writer.put(lambda s: end_run(s, run_id, reason, status))

    # ------------------------------------------------------------------ rows

    def close_stale(self) -> None:
        """Exercise runs left open by a previous run of the service (a crash) are closed: no
        session holds the robot at start-up."""
        with self._db.writer() as s:
            stale = s.scalars(select(ExerciseRun).where(ExerciseRun.ended_at.is_(None))).all()
            for row in stale:
                end_run(s, row.id, "interrupted: the service stopped during the exercise", None)
        if stale:
            _log.warning("closed %d exercise run(s) left open by a previous run", len(stale))

    def write_start(
        self,
        run: ExerciseRun,
        state: SessionState,
        patient_id: uuid.UUID,
        actor: str,
        user_id: uuid.UUID,
        spec: ExerciseSpec,
    ) -> None:
        """Write the run, its session event and its audit entry (the session must still be
        in ``state``).

        Raises:
            SessionConflictError: the session changed meanwhile.
        """
        vp = run.virtual_patient is not None
        with self._db.writer() as s:
            row = s.get(TherapySession, run.session_id)
            if row is None or row.state is not state:
                raise SessionConflictError("the session changed meanwhile (aborted?)")
            s.add(run)
            s.flush()
            s.add(
                SessionEvent(
                    session_id=run.session_id,
                    source="service",
                    kind="exercise",
                    message=f"exercise started by {actor}: {describe(spec)}"
                    + (" (virtual patient)" if vp else ""),
                )
            )
            audit.record(
                s,
                actor_id=user_id,
                actor=actor,
                action="exercise.start",
                patient_id=patient_id,
                target=f"exercise {run.id}",
                to_value={
                    "session": str(run.session_id),
                    "kind": spec.kind.value,
                    "mode": spec.mode.value,
                    "virtual_patient": vp,
                },
            )

    def write_end(
        self,
        run_id: uuid.UUID,
        reason: str,
        status: ExerciseStatus | None,
        *,
        actor: str | None = None,
        user_id: uuid.UUID | None = None,
    ) -> None:
        """Close the run now (in the caller's thread)."""
        with self._db.writer() as s:
            end_run(s, run_id, reason, status, actor=actor, user_id=user_id)


def end_run(
    s: Session,
    run_id: uuid.UUID,
    reason: str,
    status: ExerciseStatus | None,
    *,
    actor: str | None = None,
    user_id: uuid.UUID | None = None,
) -> None:
    """Close the run in ``s`` (a closed one stays as it is): its end, its counts from
    ``status``, a session event, and an audit entry when ``actor`` stopped it."""
    run = s.get(ExerciseRun, run_id)
    if run is None or run.ended_at is not None:
        return
    run.ended_at = utcnow()
    run.end_reason = reason[:500]
    if status is not None:
        run.mean_k_scale = float(status.mean_k_scale)
        run.trials_ended = int(status.trials_ended)
        run.trials_succeeded = int(status.trials_succeeded)
    s.add(
        SessionEvent(
            session_id=run.session_id,
            source="service",
            kind="exercise",
            message=f"exercise ended: {reason} ({run.trials_succeeded} of "
            f"{run.trials_ended} trials {_graded(run)})",
        )
    )
    if actor is not None:
        row = s.get(TherapySession, run.session_id)
        audit.record(
            s,
            actor_id=user_id,
            actor=actor,
            action="exercise.stop",
            patient_id=None if row is None else row.patient_id,
            target=f"exercise {run.id}",
            to_value={"session": str(run.session_id), "reason": reason[:200]},
        )


def _graded(run: ExerciseRun) -> str:
    """What a run's successful trial is: a passive one's is completed (moved by the arm)."""
    return "completed" if (run.spec or {}).get("mode") == "passive" else "succeeded"
