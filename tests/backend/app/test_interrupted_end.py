"""An interrupted session's ``ended_at`` is its last recorded sample, not the restart time
(issue 15, finding 11). The rows a crash leaves behind are written directly; the restart's
``mark_interrupted`` is the code under test (test_crash.py checks it after a real kill -9)."""

from __future__ import annotations

import datetime as dt
import uuid

import numpy as np
from fastapi.testclient import TestClient

from backend.app.context import mark_interrupted
from backend.app.db.models import RecordingChunk, SessionEvent, SessionState, TherapySession
from backend.app.recording import CODEC_ID, RECORDING_DTYPE, encode_chunk
from tests.backend.app.conftest import add_user, new_patient, new_prescription


def test_ended_at_is_the_last_sample(client: TestClient) -> None:
    h = add_user(client, "ther_int", "therapist")
    pid = new_patient(client, h)
    rx = new_prescription(client, h, pid)
    r = client.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    assert r.status_code == 201, r.text
    sid = uuid.UUID(r.json()["id"])
    db = client.app.state.ctx.db  # type: ignore[attr-defined]
    event_at = dt.datetime(2026, 3, 1, 10, 0, 0, tzinfo=dt.UTC)
    rows = np.zeros(5, dtype=RECORDING_DTYPE)
    rows["t_monotonic_s"] = [1000.0, 1000.5, 1001.0, 1001.5, 1002.0]
    rows["cycle"] = np.arange(5)
    with db.writer() as s:
        row = s.get(TherapySession, sid)
        row.state = SessionState.RUNNING
        row.started_at = event_at
        # The control process's event at monotonic 1000.0 reached the database at event_at.
        s.add(
            SessionEvent(
                session_id=sid,
                at=event_at,
                t_monotonic_s=1000.0,
                source="control",
                kind="mode",
                message="running",
            )
        )
        s.add(
            RecordingChunk(
                session_id=sid,
                seq=0,
                n_samples=len(rows),
                first_cycle=0,
                t0_monotonic_s=1000.0,
                codec=CODEC_ID,
                data=encode_chunk(rows),
            )
        )
    assert mark_interrupted(db) == 1
    got = client.get(f"/api/sessions/{sid}", headers=h).json()
    assert got["interrupted"] is True
    ended = dt.datetime.fromisoformat(got["ended_at"]).replace(tzinfo=dt.UTC)
    assert ended == event_at + dt.timedelta(seconds=2.0)  # the last sample, 2 s after it
