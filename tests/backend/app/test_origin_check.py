"""Cross-site request forgery and allowed origins (issue 15, findings 3 and 7): a change
signed in by the session cookie needs an allowed Origin (or Referer); bearer requests are
unaffected; the allowed origins are right for every documented deployment."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from backend.app.main import create_app
from backend.app.settings import Settings
from tests.backend.app.conftest import PASSWORD, add_user, make_settings

EVIL = "http://evil.example"
OWN = "http://127.0.0.1:8000"


def _cookie_client(client: TestClient) -> dict[str, str]:
    """Log a therapist in; the client keeps the cookie. Returns the bearer headers."""
    h = add_user(client, "ther_o", "therapist")
    r = client.post("/api/auth/token", data={"username": "ther_o", "password": PASSWORD})
    assert r.status_code == 200
    assert "rehab_session" in client.cookies
    return h


def test_cookie_write_from_another_origin_is_403(client: TestClient) -> None:
    _cookie_client(client)
    for headers in ({"Origin": EVIL}, {"Referer": f"{EVIL}/page"}, {"Origin": "null"}):
        r = client.post("/api/patients", json={"affected_side": "left"}, headers=headers)
        assert r.status_code == 403, (headers, r.text)
        assert "another site" in r.json()["detail"]
    # A form post (what a cross-site page can send without CORS) too:
    r = client.post(
        "/api/patients",
        content=b"affected_side=left",
        headers={"Origin": EVIL, "content-type": "application/x-www-form-urlencoded"},
    )
    assert r.status_code == 403
    r = client.post("/api/patients", json={"affected_side": "left"})  # no Origin at all
    assert r.status_code == 403
    assert "Origin header" in r.json()["detail"]
    assert client.get("/api/patients").json() == []  # nothing was created


def test_cookie_write_from_the_own_origin_works(client: TestClient) -> None:
    _cookie_client(client)
    for headers in ({"Origin": OWN}, {"Referer": f"{OWN}/#/patients"}, {"Origin": OWN + "/"}):
        r = client.post("/api/patients", json={"affected_side": "left"}, headers=headers)
        assert r.status_code == 201, r.text
    # Reads need no Origin.
    assert len(client.get("/api/patients").json()) == 3


def test_bearer_requests_are_unaffected(client: TestClient) -> None:
    h = _cookie_client(client)
    client.cookies.clear()
    r = client.post("/api/patients", json={"affected_side": "left"}, headers=h)
    assert r.status_code == 201
    r = client.post("/api/patients", json={"affected_side": "left"}, headers={**h, "Origin": EVIL})
    assert r.status_code == 201  # a browser never adds Authorization across sites


def test_login_from_another_site_is_refused_but_scripts_log_in(client: TestClient) -> None:
    data = {"username": "admin", "password": "admin-password-for-tests"}
    assert client.post("/api/auth/token", data=data, headers={"Origin": EVIL}).status_code == 403
    assert client.post("/api/auth/token", data=data).status_code == 200
    # ... also again, with the cookie of the first log-in still in the jar:
    assert client.post("/api/auth/token", data=data).status_code == 200


def test_configured_origins_are_allowed(tmp_path: Path) -> None:
    s = make_settings(tmp_path, allowed_origins=("https://rehab.clinic.example",))
    with TestClient(create_app(s)) as c:
        _cookie_client(c)
        ok = {"Origin": "https://rehab.clinic.example"}
        assert (
            c.post("/api/patients", json={"affected_side": "left"}, headers=ok).status_code == 201
        )


def test_all_interfaces_need_allowed_origins_named() -> None:
    with pytest.raises(ValidationError, match="REHAB_ALLOWED_ORIGINS"):
        Settings(host="0.0.0.0", robot="sim")
    s = Settings(host="0.0.0.0", robot="sim", allowed_origins="https://a.example, https://b:8443")
    assert s.own_origins() == ("https://a.example", "https://b:8443")  # not http://0.0.0.0:8000
    with pytest.raises(ValidationError, match="not an origin"):
        Settings(robot="sim", allowed_origins="https://a.example/path")


def test_allowed_origins_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("REHAB_HOST", "0.0.0.0")
    monkeypatch.setenv("REHAB_ALLOWED_ORIGINS", "https://localhost,https://rehab.local:8443")
    assert Settings().own_origins() == ("https://localhost", "https://rehab.local:8443")


def test_loopback_origins_are_derived(tmp_path: Path) -> None:
    s = make_settings(tmp_path, port=8001)
    assert set(s.own_origins()) == {"http://127.0.0.1:8001", "http://localhost:8001"}
