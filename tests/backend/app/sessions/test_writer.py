"""The one database writer: in order, batched, and one bad job drops only itself (SQLite)."""

from __future__ import annotations

import uuid
from collections.abc import Callable

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app.db import Database
from backend.app.db.models import SessionEvent
from backend.app.sessions.writer import BATCH, Writer
from tests.backend.app.sessions.helpers import seed_session


def _event(sid: uuid.UUID, message: str) -> SessionEvent:
    return SessionEvent(session_id=sid, source="service", kind="note", message=message)


def _adds(row: SessionEvent) -> Callable[[Session], None]:
    return lambda s: s.add(row)


def test_jobs_are_written_in_order_and_flush_waits_for_them(db: Database) -> None:
    sid = seed_session(db).id
    writer = Writer(db)
    writer.start()
    n = 3 * BATCH + 5
    for i in range(n):
        writer.put(_adds(_event(sid, f"m{i}")))
    writer.flush()
    with db.reader() as s:
        messages = s.scalars(select(SessionEvent.message).order_by(SessionEvent.id)).all()
    assert messages == [f"m{i}" for i in range(n)]
    writer.stop()
    assert writer.done == n


def test_a_failing_job_drops_only_itself(db: Database) -> None:
    sid = seed_session(db).id
    writer = Writer(db)

    def bad(_s: Session) -> None:
        raise RuntimeError("a broken write")

    for job in (
        lambda s: s.add(_event(sid, "before")),
        bad,
        lambda s: s.add(_event(sid, "after")),
    ):
        writer.put(job)
    writer.start()
    writer.stop()  # writes what is queued, then ends
    with db.reader() as s:
        messages = s.scalars(select(SessionEvent.message).order_by(SessionEvent.id)).all()
    assert messages == ["before", "after"]
