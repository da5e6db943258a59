"""Persistence on SQLite and PostgreSQL: migrations, durability settings, versioning, erasure,
and nothing partially written on a refused request."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, text

from backend.app.db import Database
from backend.app.db.models import (
    AuditEntry,
    Prescription,
    SessionEvent,
    SessionState,
    TherapySession,
)
from backend.app.main import create_app
from tests.backend.app.conftest import (
    PRESCRIPTION,
    add_user,
    admin_headers,
    make_settings,
    new_patient,
    new_prescription,
)


@pytest.fixture
def app_db(tmp_path: Path, database_url: str) -> Iterator[tuple[TestClient, Database]]:
    from pydantic import SecretStr

    settings = make_settings(tmp_path, database_url=SecretStr(database_url))
    with TestClient(create_app(settings)) as c:
        yield c, c.app.state.ctx.db  # type: ignore[attr-defined]


def _head() -> str:
    """The newest migration's revision."""
    from alembic.script import ScriptDirectory

    from backend.app.db.database import alembic_config

    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    assert head is not None
    return head


def _count(db: Database, model: Any) -> int:
    with db.reader() as s:
        return int(s.scalar(select(func.count()).select_from(model)) or 0)


def test_migrations_are_idempotent_and_durability_is_on(
    app_db: tuple[TestClient, Database],
) -> None:
    _c, db = app_db
    db.migrate()  # again: nothing to do
    with db.engine.connect() as conn:
        if db.is_sqlite:
            assert conn.execute(text("PRAGMA journal_mode")).scalar() == "wal"
            assert conn.execute(text("PRAGMA synchronous")).scalar() == 2  # FULL
            assert conn.execute(text("PRAGMA foreign_keys")).scalar() == 1
        else:
            assert conn.execute(text("SHOW synchronous_commit")).scalar() == "on"
        assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == _head()


def test_versioned_prescriptions_and_infeasible_never_active(
    app_db: tuple[TestClient, Database],
) -> None:
    c, db = app_db
    h = add_user(c, "ther", "therapist")
    pid = new_patient(c, h, caps={"k_max_n_per_m": 1000.0})
    v1 = new_prescription(c, h, pid)
    assert (v1["version"], v1["status"], v1["feasible"]) == (1, "active", True)
    too_stiff = {**PRESCRIPTION, "kx_n_per_m": 1500.0, "ky_n_per_m": 1500.0}
    before = _count(db, Prescription), _count(db, AuditEntry)
    r = c.post(f"/api/patients/{pid}/prescriptions", json=too_stiff, headers=h)
    assert r.status_code == 409
    assert any("1000" in v["message"] for v in r.json()["detail"]["violations"])
    assert (_count(db, Prescription), _count(db, AuditEntry)) == before  # nothing written
    draft = new_prescription(c, h, pid, **{**too_stiff, "activate": False})
    assert (draft["version"], draft["status"], draft["feasible"]) == (2, "draft", False)
    r = c.post(f"/api/prescriptions/{draft['id']}/activate", headers=h)
    assert r.status_code == 409
    assert r.json()["detail"]["violations"]
    v3 = new_prescription(c, h, pid, kx_n_per_m=900.0)
    assert (v3["version"], v3["status"]) == (3, "active")
    rows = c.get(f"/api/patients/{pid}/prescriptions", headers=h).json()
    assert [(r["version"], r["status"]) for r in rows] == [
        (1, "retired"),
        (2, "draft"),
        (3, "active"),
    ]


def test_caps_only_tighten_and_changes_are_audited(app_db: tuple[TestClient, Database]) -> None:
    c, _db = app_db
    h = add_user(c, "ther", "therapist")
    r = c.post(
        "/api/patients", json={"affected_side": "left", "caps": {"force_max_n": 1e5}}, headers=h
    )
    assert r.status_code == 422
    assert "clinic cap" in r.json()["detail"]
    assert c.get("/api/patients", headers=h).json() == []
    pid = new_patient(c, h, caps={"force_max_n": 40.0})
    r = c.patch(f"/api/patients/{pid}", json={"caps": {"force_max_n": 30.0}}, headers=h)
    assert r.status_code == 200
    assert r.json()["caps"]["force_max_n"] == 30.0
    log = c.get(f"/api/audit?patient_id={pid}", headers=admin_headers(c)).json()
    upd = next(e for e in log if e["action"] == "patient.update")
    assert upd["from_value"]["caps"]["force_max_n"] == 40.0
    assert upd["to_value"]["caps"]["force_max_n"] == 30.0
    assert upd["actor"] == "ther"


def test_erasure_cascades_and_retention_blocks_it(app_db: tuple[TestClient, Database]) -> None:
    c, db = app_db
    h = add_user(c, "ther", "therapist")
    pid = new_patient(c, h, retention_hold=True)
    rx = new_prescription(c, h, pid)
    r = c.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    assert r.status_code == 201
    assert c.delete(f"/api/patients/{pid}", headers=h).status_code == 409
    export = c.get(f"/api/patients/{pid}/export", headers=h).json()
    assert len(export["prescriptions"]) == 1
    assert len(export["sessions"]) == 1
    c.patch(f"/api/patients/{pid}", json={"retention_hold": False}, headers=h)
    assert c.delete(f"/api/patients/{pid}", headers=h).status_code == 204
    assert c.get(f"/api/patients/{pid}", headers=h).status_code == 404
    for model in (Prescription, TherapySession, SessionEvent):
        assert _count(db, model) == 0
    erased = c.get("/api/audit?action=patient.erase", headers=admin_headers(c)).json()
    assert erased[0]["patient_id"] == pid  # the audit log keeps the id only


def test_strict_numbers_refuse_booleans_and_strings(app_db: tuple[TestClient, Database]) -> None:
    c, db = app_db
    h = add_user(c, "ther", "therapist")
    pid = new_patient(c, h)
    for bad in ({"kx_n_per_m": False}, {"kx_n_per_m": "800"}, {"q_rad": [0.5, True]}):
        r = c.post(f"/api/patients/{pid}/prescriptions", json={**PRESCRIPTION, **bad}, headers=h)
        assert r.status_code == 422, bad
    assert _count(db, Prescription) == 0


def test_the_migrated_schema_is_the_models_schema(app_db: tuple[TestClient, Database]) -> None:
    """Migration 0002 (exercises, session_measures) creates exactly what the models declare."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from backend.app.db.models import Base

    _c, db = app_db
    with db.engine.connect() as conn:
        assert compare_metadata(MigrationContext.configure(conn), Base.metadata) == []
        tables = set(db.engine.dialect.get_table_names(conn))
    assert {"exercises", "session_measures"} <= tables


def test_migration_0004_keeps_the_sessions_of_an_older_database_and_goes_back(
    database_url: str,
) -> None:
    """A 0003 database with a session: 0004 adds the stop columns (an old session never
    stopped), and the downgrade ends a stopped session as aborted."""
    import uuid

    from alembic import command

    from backend.app.db.database import alembic_config

    db = Database(database_url)
    cfg = alembic_config()
    ids = {k: uuid.uuid4().hex for k in ("user", "patient", "rx", "session")}
    try:
        with db.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "0003")
        with db.engine.begin() as conn:
            now = "2026-01-01 00:00:00"
            conn.execute(
                text(
                    "INSERT INTO users (id, username, password_hash, role, active, created_at) "
                    "VALUES (:user, 'old', 'x', 'therapist', :t, :now)"
                ),
                {"user": ids["user"], "t": True, "now": now},
            )
            conn.execute(
                text(
                    "INSERT INTO patients (id, code, therapist_id, affected_side, notes, "
                    "retention_hold, created_at, updated_at) VALUES (:patient, 'p-old', :user, "
                    "'left', '', :f, :now, :now)"
                ),
                {**ids, "f": False, "now": now},
            )
            conn.execute(
                text(
                    "INSERT INTO prescriptions (id, patient_id, version, status, request, result, "
                    "feasible, created_by, created_at) VALUES (:rx, :patient, 1, 'active', '{}', "
                    "'{}', :t, :user, :now)"
                ),
                {**ids, "t": True, "now": now},
            )
            conn.execute(
                text(
                    "INSERT INTO therapy_sessions (id, patient_id, prescription_id, therapist_id, "
                    "state, interrupted, versions, limits, created_at) VALUES (:session, "
                    ":patient, :rx, :user, 'ended', :f, '{}', '{}', :now)"
                ),
                {**ids, "f": False, "now": now},
            )
        db.migrate()
        with db.reader() as s:
            row = s.get(TherapySession, uuid.UUID(ids["session"]))
            assert row is not None
            assert (row.stops, row.needs_calibration, row.stop_reason, row.end_reason) == (
                0,
                False,
                None,
                None,
            )
        with db.writer() as s:
            row = s.get(TherapySession, uuid.UUID(ids["session"]))
            assert row is not None
            row.state = SessionState.STOPPED
        with db.engine.begin() as conn:
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "0003")
            state = conn.execute(
                text("SELECT state FROM therapy_sessions WHERE id = :session"), ids
            ).scalar()
        assert state == "aborted"
    finally:
        db.dispose()
