"""One access rule for a session's REST routes, live stream and 3D view (issue 15, findings 5
and 8): another therapist and the admin, who get 404 over REST, cannot watch it; /live refuses
a token without the read scope and caps connections per user; any API token may e-stop."""

from __future__ import annotations

import contextlib

import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect

from tests.backend.app.conftest import PASSWORD
from tests.backend.app.test_viewer_service import (  # noqa: F401 (the fixture)
    Served,
    _login,
    _running_session,
    served,
)

pytestmark = pytest.mark.timeout(180)


@pytest.fixture(scope="module")
def running(served: Served) -> tuple[Served, str]:  # noqa: F811
    s = served
    r = s.http.post(
        "/api/users",
        json={"username": "ther_other", "password": PASSWORD, "role": "therapist"},
        headers=s.admin.headers,
    )
    assert r.status_code == 201, r.text
    _pid, sid, _rx = _running_session(s)
    return s, sid


def _token(s: Served, scopes: list[str]) -> dict[str, str]:
    r = s.http.post(
        "/api/auth/api-tokens",
        json={"name": "-".join(scopes), "scopes": scopes},
        headers=s.therapist.headers,
    )
    assert r.status_code == 201, r.text
    return {"Authorization": f"Bearer {r.json()['token']}"}


def _live(s: Served, sid: str, headers: dict[str, str]) -> ClientConnection:
    return connect(
        f"ws://127.0.0.1:{s.port}/api/sessions/{sid}/live",
        additional_headers=headers,
        open_timeout=30,
    )


def test_the_3d_view_follows_the_rest_rule_for_the_session(running: tuple[Served, str]) -> None:
    s, sid = running
    other = _login(s.http, "ther_other")
    for who, rest, view in (
        (s.therapist, 200, 200),
        (s.researcher, 200, 200),
        (other, 404, 401),
        (s.admin, 403, 401),
    ):
        assert s.http.get(f"/api/sessions/{sid}", headers=who.headers).status_code == rest
        r = s.http.get("/viewer/view", headers={"Cookie": who.cookie})
        assert r.status_code == view, (who, r.status_code)


def test_live_refuses_a_token_without_read_scope(running: tuple[Served, str]) -> None:
    s, sid = running
    with pytest.raises(InvalidStatus):
        _live(s, sid, _token(s, ["write"])).close()
    with _live(s, sid, _token(s, ["read"])) as ws:
        assert ws.recv(timeout=30)


def test_live_connections_per_user_are_capped(running: tuple[Served, str]) -> None:
    s, sid = running
    cap = s.ctx.settings.live_connections_per_user
    with contextlib.ExitStack() as stack:
        for _ in range(cap):
            stack.enter_context(_live(s, sid, s.therapist.headers))
        with pytest.raises(InvalidStatus):
            _live(s, sid, s.therapist.headers).close()
        # Another user is not affected by this user's connections.
        with _live(s, sid, s.researcher.headers) as ws:
            assert ws.recv(timeout=30)
    # Closed connections give their places back.
    with _live(s, sid, s.therapist.headers) as ws:
        assert ws.recv(timeout=30)


def test_control_and_write_tokens_may_estop(running: tuple[Served, str]) -> None:
    s, sid = running
    for scopes in (["control"], ["write"]):
        h = _token(s, scopes)
        r = s.http.post(f"/api/sessions/{sid}/estop", headers=h)
        assert r.status_code == 200, (scopes, r.text)
        r = s.http.post("/api/robot/estop", headers=h)
        assert r.status_code == 200, (scopes, r.text)
