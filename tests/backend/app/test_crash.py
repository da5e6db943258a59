"""kill -9 of the real service mid-session (uvicorn subprocess on 127.0.0.1, simulated arm),
on SQLite and PostgreSQL: after a restart the session is marked interrupted, every chunk that
was acknowledged is intact and contiguous, and at most about the last second is lost."""

from __future__ import annotations

import datetime as dt
import itertools
import os
import signal
import socket
import subprocess
import time
from pathlib import Path

import httpx
from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import RecordingChunk
from backend.app.recording import decode_chunk
from tests.backend.app.conftest import ADMIN_PASSWORD, PRESCRIPTION
from tests.processes import end_service, spawn_service


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _serve(tmp: Path, db_url: str, port: int) -> subprocess.Popen[bytes]:
    env = {
        **os.environ,
        "REHAB_DATA_DIR": str(tmp),
        "REHAB_DATABASE_URL": db_url,
        "REHAB_ADMIN_PASSWORD": ADMIN_PASSWORD,
        "REHAB_SECRET_KEY": "k" * 48,
        "REHAB_ARGON2_MEMORY_KIB": "1024",
        "REHAB_ARGON2_TIME_COST": "1",
        "REHAB_SIM_TOLERATE_STALLS": "true",
        "REHAB_CONTROL_RATE_HZ": "250",
    }
    proc = spawn_service(
        ["--port", str(port)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(tmp / f"log-{port}.txt", "wb"),  # noqa: SIM115
    )
    deadline = time.monotonic() + 60
    while True:
        try:
            httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1)
            return proc
        except httpx.TransportError:
            assert proc.poll() is None, (tmp / f"log-{port}.txt").read_text()
            assert time.monotonic() < deadline
            time.sleep(0.2)


def _crash_round(tmp: Path, db_url: str) -> None:
    port = _free_port()
    proc = _serve(tmp, db_url, port)
    try:
        c = httpx.Client(base_url=f"http://127.0.0.1:{port}/api", timeout=20)
        tok = c.post("/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        ah = {"Authorization": f"Bearer {tok.json()['access_token']}"}
        c.post(
            "/users",
            json={"username": "ther", "password": "p" * 12, "role": "therapist"},
            headers=ah,
        )
        t = c.post("/auth/token", data={"username": "ther", "password": "p" * 12}).json()
        h = {"Authorization": f"Bearer {t['access_token']}"}
        pid = c.post("/patients", json={"affected_side": "left"}, headers=h).json()["id"]
        rx = c.post(f"/patients/{pid}/prescriptions", json=PRESCRIPTION, headers=h).json()
        sid = c.post(
            f"/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h
        ).json()["id"]
        for action in ("calibrate", "recover", "arm", "start"):
            r = c.post(f"/sessions/{sid}/{action}", headers=h)
            assert r.status_code == 200, r.text
        for _ in range(6):
            time.sleep(0.5)
            c.post(f"/sessions/{sid}/heartbeat", headers=h)
        before = c.get(f"/sessions/{sid}", headers=h).json()
        assert before["state"] == "running"
        assert before["recording_chunks"] >= 1
    finally:
        killed_at = dt.datetime.now(dt.UTC)
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        end_service(proc)  # its control process ends by itself; the group is killed anyway
    killed_at_chunks = before["recording_chunks"]

    proc = _serve(tmp, db_url, port)
    try:
        c = httpx.Client(base_url=f"http://127.0.0.1:{port}/api", timeout=20)
        t = c.post("/auth/token", data={"username": "ther", "password": "p" * 12}).json()
        h = {"Authorization": f"Bearer {t['access_token']}"}
        after = c.get(f"/sessions/{sid}", headers=h).json()
        assert after["state"] == "aborted"
        assert after["interrupted"] is True
        assert "interrupted" in after["abort_reason"]
        # ended_at is the last recorded sample (before the kill), not the restart time. The
        # wall-clock anchor (an event's row) is written a few ms after its event: 1 s slack.
        ended = dt.datetime.fromisoformat(after["ended_at"]).replace(tzinfo=dt.UTC)
        started = dt.datetime.fromisoformat(after["started_at"]).replace(tzinfo=dt.UTC)
        assert started < ended < killed_at + dt.timedelta(seconds=1), (started, ended, killed_at)
        assert after["recording_chunks"] >= killed_at_chunks  # acknowledged chunks all there
    finally:
        end_service(proc)
    db = Database(db_url)
    with db.reader() as s:
        chunks = s.scalars(
            select(RecordingChunk)
            .where(RecordingChunk.session_id == __import__("uuid").UUID(sid))
            .order_by(RecordingChunk.seq)
        ).all()
        assert [ch.seq for ch in chunks] == list(range(len(chunks)))
        cycles = [decode_chunk(ch.data, ch.n_samples, ch.codec)["cycle"] for ch in chunks]
    db.dispose()
    for a, b in itertools.pairwise(cycles):
        assert int(b[0]) == int(a[-1]) + 1  # contiguous: no gap inside what was written
    span_s = (chunks[-1].t0_monotonic_s - chunks[0].t0_monotonic_s) if chunks else 0.0
    assert span_s >= 1.0  # > 1 s of the ~3 s run survived: at most about the last second lost


def test_kill_9_mid_session_sqlite(tmp_path: Path) -> None:
    _crash_round(tmp_path, f"sqlite:///{tmp_path / 'crash.sqlite3'}")


def test_kill_9_mid_session_postgresql(tmp_path: Path, postgres_url: str) -> None:
    _crash_round(tmp_path, postgres_url)
