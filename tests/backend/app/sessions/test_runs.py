"""Exercise-run bookkeeping: the open run, exactly one closer, the newest status, and the
rows (on SQLite)."""

from __future__ import annotations

import time
import uuid
from types import SimpleNamespace
from typing import cast

from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import (
    ExerciseRun,
    SessionEvent,
)
from backend.app.robot import EventKind, ExercisePhase, RobotEvent, RobotState
from backend.app.sessions.runs import ExerciseRuns, OpenRun, note_status
from backend.app.sessions.writer import Writer
from tests.backend.app.sessions.helpers import seed_session


def test_a_run_is_closed_with_the_newest_status_never_an_older_snapshot() -> None:
    """The pump and a request both read snapshots: the counts kept are the newest snapshot's
    (the stop once answered with the pump's last look, a trial short)."""
    c = cast(OpenRun, SimpleNamespace(exercise_status=None, exercise_status_t_s=10.0))

    def snap(t_s: float, trials: int | None) -> RobotState:
        ex = None if trials is None else SimpleNamespace(trials_ended=trials)
        return cast(RobotState, SimpleNamespace(t_monotonic_s=t_s, exercise=ex))

    note = note_status
    note(c, snap(9.0, 7))  # from before the exercise started
    assert c.exercise_status is None
    note(c, snap(11.0, 3))
    note(c, snap(12.0, 4))
    note(c, snap(11.5, 3))  # the pump's older look, arriving late
    note(c, snap(13.0, None))  # the exercise is gone: its last status stays
    assert c.exercise_status is not None
    assert c.exercise_status.trials_ended == 4
    assert c.exercise_status_t_s == 12.0


def _open_run(db: Database) -> ExerciseRun:
    """A session with one open exercise run."""
    session = seed_session(db)
    with db.writer() as s:
        run = ExerciseRun(
            session_id=session.id,
            spec={},
            geometry={},
            started_by=session.therapist_id,
            t_started_monotonic_s=0.0,
            trials_ended=0,
            trials_succeeded=0,
        )
        s.add(run)
        s.flush()
        s.expunge(run)
        return run


def test_exactly_one_closer_takes_the_open_run_and_a_failed_one_gives_it_back(
    db: Database,
) -> None:
    runs = ExerciseRuns(db, Writer(db))
    run = OpenRun()
    rid = uuid.uuid4()
    runs.opened(run, rid, 5.0)
    assert (run.exercise_id, run.exercise_t0_s, run.exercise_status_t_s) == (rid, 5.0, 5.0)
    assert runs.take(run) == rid
    assert runs.take(run) is None
    runs.restore(run, rid)
    assert run.exercise_id == rid
    other = uuid.uuid4()
    runs.restore(run, other)  # a run opened meanwhile is never replaced
    assert run.exercise_id == rid


def test_the_control_processs_end_is_noted_by_its_phase_not_its_text() -> None:
    run = OpenRun()

    def event(phase: ExercisePhase | None, message: str, t: float) -> RobotEvent:
        return RobotEvent(1, t, EventKind.EXERCISE, message, exercise=phase)

    ExerciseRuns.note_events(
        run,
        [
            event(ExercisePhase.TRIAL_ENDED, "exercise stopped? no: a trial ended", 1.0),
            event(None, "exercise finished", 2.0),  # text alone means nothing
        ],
    )
    assert run.exercise_end is None
    ExerciseRuns.note_events(run, [event(ExercisePhase.FINISHED, "all done", 3.0)])
    assert run.exercise_end == ("all done", 3.0)


def test_a_run_the_control_process_ended_is_closed_with_its_last_counts(db: Database) -> None:
    row = _open_run(db)
    writer = Writer(db)
    writer.start()
    runs = ExerciseRuns(db, writer)
    run = OpenRun()
    t0 = time.monotonic()  # the grace period runs on the real clock
    runs.opened(run, row.id, t0)
    status = SimpleNamespace(mean_k_scale=0.7, trials_ended=4, trials_succeeded=3)

    def snap(t_s: float) -> RobotState:
        return cast(RobotState, SimpleNamespace(t_monotonic_s=t_s, exercise=status))

    runs.track(run, snap(t0 + 0.1))
    assert run.exercise_id == row.id  # running, no end reported
    end = RobotEvent(2, t0 + 0.2, EventKind.EXERCISE, "finished", exercise=ExercisePhase.FINISHED)
    ExerciseRuns.note_events(run, [end])
    runs.track(run, snap(t0 + 0.15))  # a snapshot older than the event: not the final counts
    assert run.exercise_id == row.id
    runs.track(run, snap(t0 + 0.2))
    assert run.exercise_id is None
    writer.stop()
    with db.reader() as s:
        closed = s.get(ExerciseRun, row.id)
        assert closed is not None
        assert closed.ended_at is not None
        assert (closed.end_reason, closed.trials_ended, closed.trials_succeeded) == (
            "finished",
            4,
            3,
        )
        events = s.scalars(select(SessionEvent.message)).all()
    assert events == ["exercise ended: finished (3 of 4 trials succeeded)"]


def test_runs_left_open_by_a_crash_are_closed_at_start_up(db: Database) -> None:
    row = _open_run(db)
    ExerciseRuns(db, Writer(db)).close_stale()
    with db.reader() as s:
        closed = s.get(ExerciseRun, row.id)
        assert closed is not None
        assert closed.ended_at is not None
        assert closed.end_reason == "interrupted: the service stopped during the exercise"
