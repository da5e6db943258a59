"""Sessions nobody started are ended, never left ``created`` (SQLite): at start-up, after the
idle timeout, and never the one that holds the robot."""

from __future__ import annotations

import datetime as dt
import uuid

from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import SessionEvent, SessionState, TherapySession, utcnow
from backend.app.sessions.idle import end_created, end_idle_created
from tests.backend.app.sessions.helpers import seed_session


def _age(db: Database, sid: uuid.UUID, age_s: float) -> None:
    with db.writer() as s:
        row = s.get(TherapySession, sid)
        assert row is not None
        row.created_at = utcnow() - dt.timedelta(seconds=age_s)


def _row(db: Database, sid: uuid.UUID) -> TherapySession:
    with db.reader() as s:
        row = s.get(TherapySession, sid)
        assert row is not None
        return row


def test_a_created_session_idle_past_the_timeout_is_ended_with_its_reason(db: Database) -> None:
    old = seed_session(db, SessionState.CREATED).id
    fresh = seed_session(db, SessionState.CREATED).id
    held = seed_session(db, SessionState.CREATED).id
    running = seed_session(db, SessionState.RUNNING).id
    for sid in (old, held, running):
        _age(db, sid, 3600.0)
    n = end_idle_created(
        db, reason="not calibrated within 30 min", idle_s=1800.0, keep=frozenset({held})
    )
    assert n == 1
    row = _row(db, old)
    assert (row.state, row.end_reason) == (SessionState.ENDED, "not calibrated within 30 min")
    assert row.ended_at is not None
    assert _row(db, fresh).state is SessionState.CREATED
    assert _row(db, held).state is SessionState.CREATED  # the one being calibrated
    assert _row(db, running).state is SessionState.RUNNING
    with db.reader() as s:
        kinds = s.scalars(select(SessionEvent.kind).where(SessionEvent.session_id == old)).all()
    assert list(kinds) == ["end"]


def test_at_start_up_every_created_session_is_ended(db: Database) -> None:
    a = seed_session(db, SessionState.CREATED).id
    b = seed_session(db, SessionState.ENDED).id
    assert end_idle_created(db, reason="the service restarted", idle_s=None) == 1
    assert _row(db, a).state is SessionState.ENDED
    assert _row(db, b).end_reason is None


def test_only_the_patients_created_sessions_are_replaced(db: Database) -> None:
    mine = seed_session(db, SessionState.CREATED)
    other = seed_session(db, SessionState.CREATED)
    with db.writer() as s:
        ended = end_created(s, reason="replaced", patient_id=mine.patient_id)
    assert ended == [mine.id]
    assert _row(db, other.id).state is SessionState.CREATED
