"""Accounts: changing one's own password, the password an admin or the first start set (it must
be changed before anything else), and an admin's view and revocation of a user's API tokens.
Every action leaves an audit row."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from backend.app.main import create_app
from tests.backend.app.conftest import (
    PASSWORD,
    add_user,
    admin_headers,
    login,
    make_settings,
)

NEW_PASSWORD = "a-brand-new-password"


def _audit(c: TestClient, action: str) -> list[dict[str, Any]]:
    r = c.get("/api/audit", params={"action": action}, headers=admin_headers(c))
    assert r.status_code == 200, r.text
    rows: list[dict[str, Any]] = r.json()
    return rows


def _uid(c: TestClient, username: str) -> str:
    users = c.get("/api/users", headers=admin_headers(c)).json()
    return str(next(u["id"] for u in users if u["username"] == username))


def test_a_user_changes_their_own_password(client: TestClient) -> None:
    h = add_user(client, "ther_pw", "therapist")
    other_login = login(client, "ther_pw")
    r = client.post(
        "/api/auth/password",
        json={"current_password": "wrong-password-here", "new_password": NEW_PASSWORD},
        headers=h,
    )
    assert r.status_code == 403
    assert r.json()["detail"] == "the current password is wrong"
    same = {"current_password": PASSWORD, "new_password": PASSWORD}
    r = client.post("/api/auth/password", json=same, headers=h)
    assert r.status_code == 409
    short = {"current_password": PASSWORD, "new_password": "short"}
    assert client.post("/api/auth/password", json=short, headers=h).status_code == 422
    good = {"current_password": PASSWORD, "new_password": NEW_PASSWORD}
    r = client.post("/api/auth/password", json=good, headers=h)
    assert r.status_code == 200, r.text
    # This log-in goes on; the other one has ended; the old password no longer works.
    assert client.get("/api/auth/me", headers=h).status_code == 200
    assert client.get("/api/auth/me", headers=other_login).status_code == 401
    old = client.post("/api/auth/token", data={"username": "ther_pw", "password": PASSWORD})
    assert old.status_code == 401
    login(client, "ther_pw", NEW_PASSWORD)
    outcomes = [a["outcome"] for a in _audit(client, "user.password_change")]
    assert outcomes == ["ok", "failed"]  # newest first


def test_an_api_token_cannot_change_the_password(client: TestClient) -> None:
    h = add_user(client, "ther_tok", "therapist")
    r = client.post("/api/auth/api-tokens", json={"name": "script"}, headers=h)
    tok = {"Authorization": f"Bearer {r.json()['token']}"}
    good = {"current_password": PASSWORD, "new_password": NEW_PASSWORD}
    assert client.post("/api/auth/password", json=good, headers=tok).status_code == 403


def test_a_reset_password_must_be_changed_before_anything_else(client: TestClient) -> None:
    add_user(client, "ther_reset", "therapist")
    uid = _uid(client, "ther_reset")
    temp = "a-temporary-password"
    r = client.patch(f"/api/users/{uid}", json={"password": temp}, headers=admin_headers(client))
    assert r.status_code == 200, r.text
    assert r.json()["password_change_required"] is True
    h = login(client, "ther_reset", temp)
    me = client.get("/api/auth/me", headers=h)
    assert me.status_code == 200
    assert me.json()["password_change_required"] is True
    r = client.get("/api/patients", headers=h)
    assert r.status_code == 403
    assert r.json()["detail"].startswith("Choose a new password first")
    assert r.headers["x-password-change-required"] == "true"
    assert client.post("/api/patients", json={}, headers=h).status_code == 403
    r = client.post(
        "/api/auth/password",
        json={"current_password": temp, "new_password": NEW_PASSWORD},
        headers=h,
    )
    assert r.status_code == 200, r.text
    assert client.get("/api/auth/me", headers=h).json()["password_change_required"] is False
    assert client.get("/api/patients", headers=h).status_code == 200
    entry = _audit(client, "user.update")[0]
    assert entry["to_value"]["password"] == "reset"
    assert entry["to_value"]["password_change_required"] is True


def test_a_user_created_with_a_temporary_password(client: TestClient) -> None:
    r = client.post(
        "/api/users",
        json={
            "username": "res_new",
            "password": PASSWORD,
            "role": "researcher",
            "password_change_required": True,
        },
        headers=admin_headers(client),
    )
    assert r.status_code == 201
    assert r.json()["password_change_required"] is True
    h = login(client, "res_new")
    assert client.get("/api/patients", headers=h).status_code == 403
    assert client.post("/api/auth/logout", headers=h).status_code == 200


def test_the_printed_first_start_password_must_be_changed(tmp_path: Path, capsys: Any) -> None:
    settings = make_settings(tmp_path, admin_password=None)
    with TestClient(create_app(settings)) as c:
        out = capsys.readouterr().out
        printed = out.split("with password")[1].split()[0]
        h = login(c, "admin", printed)
        assert c.get("/api/auth/me", headers=h).json()["password_change_required"] is True
        r = c.get("/api/users", headers=h)
        assert r.status_code == 403
        assert "new password" in r.json()["detail"]
        r = c.post(
            "/api/auth/password",
            json={"current_password": printed, "new_password": NEW_PASSWORD},
            headers=h,
        )
        assert r.status_code == 200, r.text
        assert c.get("/api/users", headers=h).status_code == 200


def test_an_admin_sees_and_revokes_a_users_api_tokens(client: TestClient) -> None:
    h = add_user(client, "ther_api", "therapist")
    uid = _uid(client, "ther_api")
    made = [
        client.post("/api/auth/api-tokens", json={"name": n}, headers=h).json()
        for n in ("notebook", "export script")
    ]
    ah = admin_headers(client)
    r = client.get(f"/api/users/{uid}/api-tokens", headers=ah)
    assert r.status_code == 200
    assert {t["name"] for t in r.json()} == {"notebook", "export script"}
    assert all("token" not in t for t in r.json())  # the secret is never shown again
    assert client.get(f"/api/users/{uid}/api-tokens", headers=h).status_code == 403
    first = made[0]
    r = client.delete(f"/api/users/{uid}/api-tokens/{first['id']}", headers=ah)
    assert r.status_code == 200
    assert r.json()["revoked"] is True
    assert (
        client.get(
            "/api/auth/me", headers={"Authorization": f"Bearer {first['token']}"}
        ).status_code
        == 401
    )
    second = {"Authorization": f"Bearer {made[1]['token']}"}
    assert client.get("/api/auth/me", headers=second).status_code == 200
    other = _uid(client, "admin")
    assert (
        client.delete(f"/api/users/{other}/api-tokens/{made[1]['id']}", headers=ah).status_code
        == 404
    )
    assert _audit(client, "api_token.revoke")[0]["target"] == f"api_token {first['id']}"
