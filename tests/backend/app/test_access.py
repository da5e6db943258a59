"""Access control: the role × route matrix, the two-therapist test, tokens and log-in rules."""

from __future__ import annotations

import uuid
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.backend.app.conftest import (
    PASSWORD,
    add_user,
    admin_headers,
    login,
    new_patient,
    new_prescription,
)

ROLES = ("anonymous", "admin", "therapist", "other_therapist", "researcher")


@pytest.fixture
def world(client: TestClient) -> dict[str, Any]:
    """Users of every role, one patient of 'therapist' with a prescription and a session."""
    h = {
        "anonymous": {},
        "admin": admin_headers(client),
        "therapist": add_user(client, "ther_a", "therapist"),
        "other_therapist": add_user(client, "ther_b", "therapist"),
        "researcher": add_user(client, "res_a", "researcher"),
    }
    pid = new_patient(client, h["therapist"])
    rx = new_prescription(client, h["therapist"], pid)
    r = client.post(
        f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h["therapist"]
    )
    assert r.status_code == 201
    return {"h": h, "pid": pid, "rx": rx["id"], "sid": r.json()["id"]}


# (method, path template, body, expected status per role: anonymous, admin, therapist,
#  other_therapist, researcher). 503: the robot is disabled in these tests (auth passed).
MATRIX: list[tuple[str, str, Any, tuple[int, int, int, int, int]]] = [
    ("GET", "/api/health", None, (200, 200, 200, 200, 200)),
    ("GET", "/api/auth/me", None, (401, 200, 200, 200, 200)),
    ("GET", "/api/users", None, (401, 200, 403, 403, 403)),
    ("GET", "/api/audit", None, (401, 200, 403, 403, 403)),
    ("GET", "/api/patients", None, (401, 403, 200, 200, 200)),
    ("POST", "/api/patients", {"affected_side": "right"}, (401, 403, 201, 201, 403)),
    ("GET", "/api/patients/{pid}", None, (401, 403, 200, 404, 200)),
    ("PATCH", "/api/patients/{pid}", {"notes": "x"}, (401, 403, 200, 404, 403)),
    ("GET", "/api/patients/{pid}/export", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/patients/{pid}/prescriptions", None, (401, 403, 200, 404, 200)),
    ("POST", "/api/patients/{pid}/prescriptions", "RX", (401, 403, 201, 404, 403)),
    ("GET", "/api/prescriptions/{rx}", None, (401, 403, 200, 404, 200)),
    ("POST", "/api/prescriptions/{rx}/activate", None, (401, 403, 200, 404, 403)),
    ("GET", "/api/patients/{pid}/sessions", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/sessions/{sid}", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/sessions/{sid}/events", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/sessions/{sid}/recording/metadata", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/sessions/{sid}/recording.csv", None, (401, 403, 409, 404, 409)),
    ("POST", "/api/sessions/{sid}/calibrate", None, (401, 403, 503, 404, 403)),
    ("POST", "/api/sessions/{sid}/arm", None, (401, 403, 409, 404, 403)),
    ("POST", "/api/sessions/{sid}/heartbeat", None, (401, 403, 409, 404, 403)),
    ("POST", "/api/sessions/{sid}/estop", None, (401, 503, 503, 404, 503)),
    ("POST", "/api/sessions/{sid}/prescription", "MAP", (401, 403, 201, 404, 403)),
    ("POST", "/api/sessions/{sid}/exercise", "EX", (401, 403, 409, 404, 403)),
    ("POST", "/api/sessions/{sid}/exercise/stop", None, (401, 403, 409, 404, 403)),
    ("GET", "/api/sessions/{sid}/exercises", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/sessions/{sid}/measures", None, (401, 403, 409, 404, 409)),
    ("GET", "/api/sessions/{sid}/fhir", None, (401, 403, 409, 404, 409)),
    ("GET", "/api/patients/{pid}/progress", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/patients/{pid}/progress.csv", None, (401, 403, 200, 404, 200)),
    ("GET", "/api/robot", None, (401, 200, 200, 200, 200)),
    ("POST", "/api/robot/estop", None, (401, 503, 503, 503, 503)),
    ("POST", "/api/stiffness/map", "MAP", (200, 200, 200, 200, 200)),
]


@pytest.mark.parametrize(("method", "path", "body", "expected"), MATRIX, ids=lambda v: str(v))
def test_role_route_matrix(
    client: TestClient,
    world: dict[str, Any],
    method: str,
    path: str,
    body: Any,
    expected: tuple[int, ...],
) -> None:
    from tests.backend.app.conftest import PRESCRIPTION

    url = path.format(**world)
    if body == "RX":
        body = {**PRESCRIPTION, "activate": False}
    elif body == "MAP":
        body = {k: v for k, v in PRESCRIPTION.items() if k != "activate"}
    elif body == "EX":
        body = {"kind": "reach", "mode": "passive"}
    got = {}
    for role in ROLES:
        client.cookies.clear()  # log-ins set the cookie; the matrix uses headers only
        r = client.request(method, url, json=body, headers=world["h"][role])
        got[role] = r.status_code
        if r.status_code >= 400:
            assert r.json()["detail"], r.text  # every error says what is wrong
    assert got == dict(zip(ROLES, expected, strict=True))


def test_two_therapists_cannot_reach_each_others_patients(
    client: TestClient, world: dict[str, Any]
) -> None:
    h = world["h"]
    mine = new_patient(client, h["other_therapist"], notes="B's patient")
    # A does not see B's patient anywhere, and B's is a 404 (not 403) for A ...
    listed = {p["id"] for p in client.get("/api/patients", headers=h["therapist"]).json()}
    assert mine not in listed
    assert world["pid"] in listed
    r = client.get(f"/api/patients/{mine}", headers=h["therapist"])
    assert r.status_code == 404
    assert r.json()["detail"] == "patient not found"
    unknown = client.get(f"/api/patients/{uuid.uuid4()}", headers=h["therapist"])
    assert unknown.status_code == 404  # same answer as unknown
    assert unknown.json() == r.json()
    # ... cannot change or erase it ...
    assert client.delete(f"/api/patients/{mine}", headers=h["therapist"]).status_code == 404
    r = client.patch(f"/api/patients/{mine}", json={"notes": "hijack"}, headers=h["therapist"])
    assert r.status_code == 404
    assert client.get(f"/api/patients/{mine}", headers=h["other_therapist"]).json()["notes"] == (
        "B's patient"
    )
    # ... and each denial is in the audit log.
    denials = client.get("/api/audit?action=access.denied", headers=h["admin"]).json()
    assert {d["patient_id"] for d in denials} == {mine}
    assert all(d["actor"] == "ther_a" and d["outcome"] == "denied" for d in denials)
    assert len(denials) == 3


def test_researcher_sees_pseudonymised_data_only(client: TestClient, world: dict[str, Any]) -> None:
    h = world["h"]
    p = client.get(f"/api/patients/{world['pid']}", headers=h["researcher"]).json()
    assert p["notes"] is None
    assert p["code"].startswith("P-")
    assert client.get(f"/api/patients/{world['pid']}", headers=h["therapist"]).json()["notes"]


def test_api_tokens_are_scoped_revocable_and_cannot_arm(
    client: TestClient, world: dict[str, Any]
) -> None:
    h = world["h"]["therapist"]
    r = client.post("/api/auth/api-tokens", json={"name": "nb", "scopes": ["read"]}, headers=h)
    assert r.status_code == 201
    tok = r.json()["token"]
    th = {"Authorization": f"Bearer {tok}"}
    assert client.get("/api/patients", headers=th).status_code == 200
    assert client.post("/api/patients", json={"affected_side": "left"}, headers=th).status_code == (
        403
    )
    # a token cannot mint tokens
    r2 = client.post("/api/auth/api-tokens", json={"name": "x"}, headers=th)
    assert r2.status_code == 403
    ctl = client.post(
        "/api/auth/api-tokens", json={"name": "c", "scopes": ["read", "control"]}, headers=h
    ).json()
    r3 = client.post(
        f"/api/sessions/{world['sid']}/arm", headers={"Authorization": f"Bearer {ctl['token']}"}
    )
    assert r3.status_code == 403
    assert "password" in r3.json()["detail"]
    assert client.delete(f"/api/auth/api-tokens/{r.json()['id']}", headers=h).status_code == 200
    assert client.get("/api/patients", headers=th).status_code == 401


def test_logout_revokes_the_token_and_cookie_auth_works(client: TestClient) -> None:
    add_user(client, "ther_c", "therapist")
    r = client.post("/api/auth/token", data={"username": "ther_c", "password": PASSWORD})
    cookie = r.headers["set-cookie"].lower()
    assert "httponly" in cookie
    assert "samesite=strict" in cookie
    assert client.get("/api/auth/me").status_code == 200  # the cookie alone
    h = {"Authorization": f"Bearer {r.json()['access_token']}"}
    assert client.post("/api/auth/logout", headers=h).status_code == 200
    client.cookies.clear()
    assert client.get("/api/auth/me", headers=h).status_code == 401


def test_forged_and_foreign_tokens_are_401(client: TestClient) -> None:
    import jwt

    forged = jwt.encode({"sub": str(uuid.uuid4()), "jti": "x", "exp": 2**31}, "k" * 40)
    for t in (forged, "rst_not-a-token", "garbage"):
        assert client.get("/api/auth/me", headers={"Authorization": f"Bearer {t}"}).status_code == (
            401
        )


def test_login_is_rate_limited_and_wrong_passwords_are_401(tmp_path: Any) -> None:
    from backend.app.main import create_app
    from tests.backend.app.conftest import make_settings

    with TestClient(create_app(make_settings(tmp_path, login_attempts_per_minute=3))) as c:
        for _ in range(3):
            r = c.post("/api/auth/token", data={"username": "nobody", "password": "x" * 12})
            assert r.status_code == 401
        r = c.post("/api/auth/token", data={"username": "nobody", "password": "x" * 12})
        assert r.status_code == 429
        assert "Retry-After" in r.headers


def test_deactivated_user_loses_access(client: TestClient) -> None:
    h = add_user(client, "ther_d", "therapist")
    users = client.get("/api/users", headers=admin_headers(client)).json()
    uid = next(u["id"] for u in users if u["username"] == "ther_d")
    r = client.patch(f"/api/users/{uid}", json={"active": False}, headers=admin_headers(client))
    assert r.status_code == 200
    assert client.get("/api/auth/me", headers=h).status_code == 401
    r = client.post("/api/auth/token", data={"username": "ther_d", "password": PASSWORD})
    assert r.status_code == 401
    _ = login  # re-exported helper
