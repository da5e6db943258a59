"""The cache of validated credentials: a request answered from it reads no credential rows, and
every change to users, auth sessions or API tokens takes effect at the next request. And the
size of the thread pool the blocking routes run in."""

from __future__ import annotations

import datetime as dt
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from fastapi.testclient import TestClient
from sqlalchemy import event

from backend.app.db.models import Role, utcnow
from backend.app.deps import Principal, PrincipalCache, Scope, Via
from tests.backend.app.conftest import PASSWORD, add_user, admin_headers, login


@contextmanager
def statements(c: TestClient) -> Iterator[list[str]]:
    """The SQL the app's engine runs inside the block."""
    engine = c.app.state.ctx.db.engine  # type: ignore[attr-defined]
    seen: list[str] = []

    def record(_conn: Any, _cursor: Any, sql: str, *_args: Any) -> None:
        seen.append(sql.lower())

    event.listen(engine, "before_cursor_execute", record)
    try:
        yield seen
    finally:
        event.remove(engine, "before_cursor_execute", record)


def _credential_reads(sql: list[str]) -> list[str]:
    return [s for s in sql if any(t in s for t in ("auth_sessions", "api_tokens", "from users"))]


def test_a_validated_token_is_answered_from_memory(client: TestClient) -> None:
    h = add_user(client, "cache_a", "therapist")
    with statements(client) as first:
        assert client.get("/api/patients", headers=h).status_code == 200
    assert _credential_reads(first), first  # the first request reads the token's rows
    with statements(client) as second:
        assert client.get("/api/patients", headers=h).status_code == 200
    assert second, second
    assert not _credential_reads(second), second


def test_changes_to_credentials_take_effect_at_the_next_request(client: TestClient) -> None:
    admin = admin_headers(client)
    # log-out (the token was cached by its own use)
    h = add_user(client, "cache_b", "therapist")
    assert client.get("/api/patients", headers=h).status_code == 200
    assert client.post("/api/auth/logout", headers=h).status_code == 200
    client.cookies.clear()
    assert client.get("/api/patients", headers=h).status_code == 401
    # deactivation by an admin, of a token in use
    h = login(client, "cache_b")
    assert client.get("/api/patients", headers=h).status_code == 200
    users = client.get("/api/users", headers=admin).json()
    uid = next(u["id"] for u in users if u["username"] == "cache_b")
    assert client.patch(f"/api/users/{uid}", json={"active": False}, headers=admin).is_success
    assert client.get("/api/patients", headers=h).status_code == 401
    # a role change is seen at once (a therapist made researcher may no longer write)
    h = add_user(client, "cache_c", "therapist")
    assert client.get("/api/patients", headers=h).status_code == 200
    users = client.get("/api/users", headers=admin).json()
    uid = next(u["id"] for u in users if u["username"] == "cache_c")
    r = client.patch(f"/api/users/{uid}", json={"role": "researcher"}, headers=admin)
    assert r.is_success, r.text
    r = client.get("/api/auth/me", headers=h)
    assert r.status_code == 200
    assert r.json()["role"] == "researcher"
    r = client.post("/api/patients", json={"affected_side": "left"}, headers=h)
    assert r.status_code == 403
    # a revoked API token
    h = add_user(client, "cache_d", "therapist")
    r = client.post("/api/auth/api-tokens", json={"name": "script", "scopes": ["read"]}, headers=h)
    assert r.status_code == 201, r.text
    tok = {"Authorization": f"Bearer {r.json()['token']}"}
    assert client.get("/api/patients", headers=tok).status_code == 200
    assert client.delete(f"/api/auth/api-tokens/{r.json()['id']}", headers=h).is_success
    assert client.get("/api/patients", headers=tok).status_code == 401
    _ = PASSWORD


def _principal() -> Principal:
    return Principal(uuid.uuid4(), "u", Role.THERAPIST, Via.PASSWORD, "jti", frozenset(Scope))


def test_an_entry_lasts_until_its_ttl_its_expiry_or_a_new_version() -> None:
    cache = PrincipalCache(ttl_s=60.0)
    p, key = _principal(), PrincipalCache.key("a token")
    later = utcnow() + dt.timedelta(hours=1)
    cache.put(key, p, 7, later)
    assert cache.get(key, 7) is p
    assert cache.get(key, 8) is None  # a credential changed since it was read
    assert cache.get(PrincipalCache.key("another token"), 7) is None
    cache.put(key, p, 7, utcnow() - dt.timedelta(seconds=1))  # the credential has expired
    assert cache.get(key, 7) is None
    short = PrincipalCache(ttl_s=0.0)
    short.put(key, p, 7, later)
    assert short.get(key, 7) is None
    bounded = PrincipalCache(ttl_s=60.0, max_entries=2)
    for i in range(5):
        bounded.put(PrincipalCache.key(str(i)), p, 1, later)
    assert len(bounded._entries) <= 2


def test_the_thread_pool_has_the_configured_size(tmp_path: Any) -> None:
    """``REHAB_WORKER_THREADS`` sizes the pool the blocking routes run in (the event loop keeps
    its share of the interpreter for the live stream and the e-stop)."""
    import anyio.to_thread

    from backend.app.main import create_app
    from tests.backend.app.conftest import make_settings

    with TestClient(create_app(make_settings(tmp_path, worker_threads=6))) as c:
        portal = c.portal
        assert portal is not None

        def tokens() -> float:
            return anyio.to_thread.current_default_thread_limiter().total_tokens

        assert portal.call(tokens) == 6
        assert c.get("/api/health").status_code == 200
