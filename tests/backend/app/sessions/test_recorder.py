"""The recording of the holding session: chunks in order with their gaps counted, and the
control process's events as the session's events (SQLite)."""

from __future__ import annotations

import time
import uuid

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import RecordingChunk, SessionEvent
from backend.app.recording import Chunker, decode_chunk
from backend.app.robot import EventKind, RobotEvent
from backend.app.sessions.recorder import Recorder, Recording, recording_stats
from backend.app.sessions.writer import Writer
from backend.control.blackbox import BLACKBOX_DTYPE
from tests.backend.app.sessions.helpers import seed_session


def rows(first_cycle: int, n: int, period_s: float = 0.01) -> NDArray[np.void]:
    out = np.zeros(n, dtype=BLACKBOX_DTYPE)
    out["cycle"] = np.arange(first_cycle, first_cycle + n)
    out["t_monotonic_s"] = out["cycle"] * period_s
    return out


def test_chunks_count_samples_and_gaps() -> None:
    rec = Recording(Chunker(1.0))
    sid = uuid.uuid4()
    a = rec.chunk(sid, rows(0, 10))
    b = rec.chunk(sid, rows(10, 5))  # contiguous
    c = rec.chunk(sid, rows(20, 5))  # cycles 15..19 lost
    assert rec.chunk(sid, rows(0, 0)) is None
    assert a is not None
    assert b is not None
    assert c is not None
    assert [x.seq for x in (a, b, c)] == [0, 1, 2]
    assert [x.first_cycle for x in (a, b, c)] == [0, 10, 20]
    assert (rec.samples, rec.chunks, rec.dropped_gaps, rec.last_cycle) == (20, 3, 1, 24)


def test_the_black_box_is_chunked_per_period_and_flushed_at_the_end(db: Database) -> None:
    sid = seed_session(db).id
    writer = Writer(db)
    writer.start()
    batches = [rows(i * 25, 25) for i in range(10)]  # 2.5 s at 100 Hz
    pending = list(batches)

    def drain() -> list[NDArray[np.void]]:
        out = pending[:3]
        del pending[:3]
        return out

    recorder = Recorder(writer, drain)
    rec = Recording(Chunker(1.0))
    recorder.drain(None, None)  # no session records: dropped
    assert len(pending) == 7
    for _ in range(2):
        recorder.drain(sid, rec)
    recorder.finish(sid, rec)  # the rest, then what the chunker held
    writer.flush()
    with db.reader() as s:
        chunks = s.scalars(select(RecordingChunk).order_by(RecordingChunk.seq)).all()
        assert recording_stats(s, sid) == (len(chunks), 7 * 25)
    cycles = np.concatenate([decode_chunk(ch.data, ch.n_samples)["cycle"] for ch in chunks])
    assert cycles.tolist() == list(range(3 * 25, 10 * 25))
    assert len(chunks) == 2
    assert rec.dropped_gaps == 0
    writer.stop()


def test_control_events_become_the_sessions_events(db: Database) -> None:
    sid = seed_session(db).id
    writer = Writer(db)
    writer.start()
    recorder = Recorder(writer, list)
    t = time.monotonic()
    recorder.events(
        sid,
        [RobotEvent(1, t, EventKind.ARMED, "armed"), RobotEvent(2, t, EventKind.FAULT, "x" * 2000)],
    )
    recorder.events(sid, [])
    writer.stop()
    with db.reader() as s:
        events = s.scalars(select(SessionEvent).order_by(SessionEvent.id)).all()
        assert [(e.source, e.kind, len(e.message)) for e in events] == [
            ("control", "armed", 5),
            ("control", "fault", 1000),
        ]
