"""Low findings of issue 15 (9, 10, 12, 13): the same 404 for another therapist's session as
for an unknown one; API tokens end with a password change or deactivation and an admin can
revoke them; the SQLite files are private; q out of range is an error about q; user names
are unique regardless of case (with a migration); 405 answers name every allowed method."""

from __future__ import annotations

import stat
import uuid
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import text

from backend.app.db import Database
from tests.backend.app.conftest import (
    PASSWORD,
    add_user,
    admin_headers,
    new_patient,
    new_prescription,
)


def _uid(c: TestClient, name: str) -> str:
    users = c.get("/api/users", headers=admin_headers(c)).json()
    return str(next(u["id"] for u in users if u["username"] == name))


def test_another_therapists_session_is_the_same_404_as_an_unknown_one(
    client: TestClient,
) -> None:
    a = add_user(client, "ther_a", "therapist")
    b = add_user(client, "ther_b", "therapist")
    pid = new_patient(client, b)
    rx = new_prescription(client, b, pid)
    r = client.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=b)
    sid = r.json()["id"]
    for path in ("/api/sessions/{}", "/api/sessions/{}/events"):
        theirs = client.get(path.format(sid), headers=a)
        unknown = client.get(path.format(uuid.uuid4()), headers=a)
        assert theirs.status_code == unknown.status_code == 404, path
        assert theirs.json() == unknown.json() == {"detail": "session not found"}
    theirs = client.get(f"/api/prescriptions/{rx['id']}", headers=a)
    unknown = client.get(f"/api/prescriptions/{uuid.uuid4()}", headers=a)
    assert theirs.status_code == unknown.status_code == 404
    assert theirs.json() == unknown.json() == {"detail": "prescription not found"}


def _api_token(c: TestClient, h: dict[str, str]) -> dict[str, str]:
    r = c.post("/api/auth/api-tokens", json={"name": "script", "scopes": ["read"]}, headers=h)
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['token']}"}


def test_api_tokens_end_with_a_password_change(client: TestClient) -> None:
    h = add_user(client, "ther_pw", "therapist")
    tok = _api_token(client, h)
    assert client.get("/api/auth/me", headers=tok).status_code == 200
    r = client.patch(
        f"/api/users/{_uid(client, 'ther_pw')}",
        json={"password": "another-long-password"},
        headers=admin_headers(client),
    )
    assert r.status_code == 200
    client.cookies.clear()
    assert client.get("/api/auth/me", headers=tok).status_code == 401


def test_api_tokens_do_not_come_back_on_reactivation(client: TestClient) -> None:
    h = add_user(client, "ther_re", "therapist")
    tok = _api_token(client, h)
    uid, ah = _uid(client, "ther_re"), admin_headers(client)
    assert client.patch(f"/api/users/{uid}", json={"active": False}, headers=ah).status_code == 200
    assert client.patch(f"/api/users/{uid}", json={"active": True}, headers=ah).status_code == 200
    client.cookies.clear()
    assert client.get("/api/auth/me", headers=tok).status_code == 401


def test_admin_revokes_a_users_api_tokens(client: TestClient) -> None:
    h = add_user(client, "ther_rv", "therapist")
    toks = [_api_token(client, h), _api_token(client, h)]
    uid, ah = _uid(client, "ther_rv"), admin_headers(client)
    client.cookies.clear()
    assert client.delete(f"/api/users/{uid}/api-tokens", headers=h).status_code == 403
    r = client.delete(f"/api/users/{uid}/api-tokens", headers=ah)
    assert r.status_code == 200
    assert "revoked 2 API token(s)" in r.json()["message"]
    for t in toks:
        assert client.get("/api/auth/me", headers=t).status_code == 401
    assert client.get("/api/auth/me", headers=h).status_code == 200  # the log-in stays
    assert client.delete(f"/api/users/{uuid.uuid4()}/api-tokens", headers=ah).status_code == 404
    audit = client.get("/api/audit", params={"action": "api_token.revoke_all"}, headers=ah)
    assert audit.json()[0]["to_value"] == {"revoked": 2}


def test_sqlite_files_are_private(client: TestClient, tmp_path: Path) -> None:
    add_user(client, "ther_files", "therapist")  # a write: the WAL exists
    assert stat.S_IMODE(tmp_path.stat().st_mode) == 0o700
    files = [tmp_path / f"rehab.sqlite3{s}" for s in ("", "-wal", "-shm")]
    assert files[0].exists()
    assert files[1].exists()
    for f in files:
        if f.exists():
            assert stat.S_IMODE(f.stat().st_mode) == 0o600, f


def test_q_out_of_range_is_an_error_about_q(client: TestClient) -> None:
    body = {"q_rad": [1e308, 1e308], "kx_n_per_m": 1500, "ky_n_per_m": 1500}
    r = client.post("/api/stiffness/map", json=body)
    assert r.status_code == 422
    assert {tuple(e["loc"]) for e in r.json()["detail"]} == {
        ("body", "q_rad", 0),
        ("body", "q_rad", 1),
    }
    assert "kd" not in r.text


def test_user_names_are_unique_regardless_of_case(client: TestClient) -> None:
    ah = admin_headers(client)
    body = {"username": "ADMIN", "password": PASSWORD, "role": "therapist"}
    r = client.post("/api/users", json=body, headers=ah)
    assert r.status_code == 409
    assert "case" in r.json()["detail"]
    add_user(client, "T.Smith", "therapist")
    r = client.post("/api/auth/token", data={"username": "t.smith", "password": PASSWORD})
    assert r.status_code == 200  # log-in ignores case


def test_the_database_refuses_a_second_spelling(tmp_path: Path) -> None:
    db = Database(f"sqlite:///{tmp_path / 'x.sqlite3'}")
    db.migrate()
    insert = text(
        "INSERT INTO users (id, username, password_hash, role, active, created_at) "
        "VALUES (:id, :name, 'h', 'ADMIN', 1, '2026-01-01')"
    )
    with db.engine.begin() as conn:
        conn.execute(insert, {"id": uuid.uuid4().hex, "name": "admin"})
    with pytest.raises(Exception, match=r"(?i)unique"), db.engine.begin() as conn:
        conn.execute(insert, {"id": uuid.uuid4().hex, "name": "Admin"})
    db.dispose()


def test_the_migration_names_clashing_names(tmp_path: Path) -> None:
    from alembic import command

    from backend.app.db.database import alembic_config

    db = Database(f"sqlite:///{tmp_path / 'y.sqlite3'}")
    cfg = alembic_config()
    with db.engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0002")
        for name in ("admin", "ADMIN"):
            conn.execute(
                text(
                    "INSERT INTO users (id, username, password_hash, role, active, created_at) "
                    "VALUES (:id, :name, 'h', 'ADMIN', 1, '2026-01-01')"
                ),
                {"id": uuid.uuid4().hex, "name": name},
            )
    with pytest.raises(RuntimeError, match="admin"):
        db.migrate()
    db.dispose()


def test_405_names_every_allowed_method(client: TestClient) -> None:
    r = client.put("/api/patients", headers=admin_headers(client))
    assert r.status_code == 405
    assert set(r.headers["allow"].split(", ")) == {"GET", "POST"}
    assert "GET, POST" in r.json()["detail"]
    r = client.get("/api/auth/token")
    assert r.status_code == 405
    assert r.headers["allow"] == "POST"


def test_a_sqlite_database_given_by_url_is_private_too(tmp_path: Path) -> None:
    from backend.app.main import create_app
    from tests.backend.app.conftest import make_settings

    shared = tmp_path / "shared"
    shared.mkdir(mode=0o755)
    url = f"sqlite:///{shared / 'elsewhere.sqlite3'}"
    with TestClient(create_app(make_settings(tmp_path / "d", database_url=url))) as c:
        add_user(c, "ther_url", "therapist")
    assert stat.S_IMODE((shared / "elsewhere.sqlite3").stat().st_mode) == 0o600
    assert stat.S_IMODE(shared.stat().st_mode) == 0o755  # a folder it does not own: unchanged
