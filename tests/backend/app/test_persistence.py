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
from backend.app.db.models import AuditEntry, Prescription, SessionEvent, TherapySession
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
        assert conn.execute(text("SELECT version_num FROM alembic_version")).scalar() == "0004"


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
