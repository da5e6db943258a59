"""Login throttling that protects without locking out (issue 15, finding 4): failures slow
their own (account, client) down exponentially; the account's owner from another client logs
in; forwarding headers count only from configured proxies; failed log-ins name the client."""

from __future__ import annotations

import secrets
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from backend.app.main import create_app
from backend.app.security import LoginThrottle, TooManyAttemptsError
from tests.backend.app.conftest import ADMIN_PASSWORD, PASSWORD, add_user, make_settings
from tests.live_service import running_service


def _throttle() -> LoginThrottle:
    return LoginThrottle(free_failures=3, global_failures_per_minute=1000)


def test_back_off_doubles_per_failure_and_is_per_account_and_client() -> None:
    t = _throttle()
    for _ in range(3):
        t.check("Alice", "1.1.1.1", now=0.0)
        t.failed("alice", "1.1.1.1", now=0.0)
    with pytest.raises(TooManyAttemptsError) as e:
        t.check("alice", "1.1.1.1", now=0.0)
    assert e.value.retry_after_s == pytest.approx(2.0)
    t.check("alice", "1.1.1.1", now=2.0)  # waited
    t.failed("alice", "1.1.1.1", now=2.0)
    with pytest.raises(TooManyAttemptsError) as e:
        t.check("alice", "1.1.1.1", now=3.0)
    assert e.value.retry_after_s == pytest.approx(3.0)  # 4 s after the last failure
    # Another client, or another account from the same client, is not held back.
    t.check("alice", "2.2.2.2", now=3.0)
    t.check("bob", "1.1.1.1", now=3.0)


def test_a_success_clears_and_a_quiet_minute_forgives() -> None:
    t = _throttle()
    for _ in range(3):
        t.failed("alice", "1.1.1.1", now=0.0)
    t.succeeded("alice", "1.1.1.1")
    t.check("alice", "1.1.1.1", now=0.0)
    for _ in range(3):
        t.failed("carol", "1.1.1.1", now=0.0)
    t.check("carol", "1.1.1.1", now=61.0)  # one failure forgiven


def test_a_client_spraying_accounts_is_slowed_down() -> None:
    t = _throttle()
    for i in range(12):  # 4 x free failures, one per account
        t.failed(f"user{i}", "6.6.6.6", now=0.0)
    with pytest.raises(TooManyAttemptsError):
        t.check("someone-else", "6.6.6.6", now=0.0)
    t.check("someone-else", "7.7.7.7", now=0.0)


def test_global_cap_holds_back_failing_clients_only() -> None:
    t = LoginThrottle(free_failures=100, global_failures_per_minute=10)
    for i in range(20):
        t.failed("admin", f"10.0.0.{i}", now=0.0)
    with pytest.raises(TooManyAttemptsError):
        t.check("admin", "10.0.0.1", now=1.0)
    t.check("admin", "192.168.1.5", now=1.0)  # a clean client
    t.check("admin", "10.0.0.1", now=61.0)  # the minute passed


def test_memory_is_bounded() -> None:
    t = LoginThrottle(free_failures=3, global_failures_per_minute=10**6, max_entries=100)
    for i in range(1000):
        t.failed(f"u{i}", f"c{i}", now=float(i))
    assert len(t._pairs) <= 101
    assert len(t._clients) <= 101


def test_hammering_one_account_does_not_lock_its_owner_out(tmp_path: Path) -> None:
    settings = make_settings(tmp_path, login_attempts_per_minute=3)
    app = create_app(settings)
    with TestClient(app, client=("203.0.113.9", 4000)) as attacker:
        add_user(attacker, "ther_t", "therapist")
        codes = [
            attacker.post(
                "/api/auth/token", data={"username": "THER_T", "password": "wrong-password!"}
            ).status_code
            for _ in range(10)
        ]
        assert codes[:3] == [401, 401, 401]
        assert set(codes[3:]) == {429}
        r = attacker.post("/api/auth/token", data={"username": "ther_t", "password": PASSWORD})
        assert r.status_code == 429
        assert int(r.headers["Retry-After"]) >= 1
        # The owner, from their own workstation, while the attacker keeps hammering:
        with TestClient(app, client=("192.0.2.20", 5000)) as owner:
            r = owner.post("/api/auth/token", data={"username": "ther_t", "password": PASSWORD})
            assert r.status_code == 200, r.text
            # and the admin from a third address:
        with TestClient(app, client=("192.0.2.30", 5000)) as admin:
            r = admin.post(
                "/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD}
            )
            assert r.status_code == 200
            h = {"Authorization": f"Bearer {r.json()['access_token']}"}
            rows = admin.get("/api/audit", params={"action": "auth.login"}, headers=h).json()
        failed = [a for a in rows if a["outcome"] == "failed"]
        assert failed
        assert all(a["to_value"] == {"client": "203.0.113.9"} for a in failed)


def _failed_login_client(url: str, forwarded_for: str) -> str:
    with httpx.Client(base_url=url, timeout=30) as c:
        r = c.post(
            "/api/auth/token",
            data={"username": "nobody", "password": "wrong-password!"},
            headers={"X-Forwarded-For": forwarded_for},
        )
        assert r.status_code == 401
        r = c.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        rows = c.get("/api/audit", params={"action": "auth.login"}, headers=h).json()
    (row,) = [a for a in rows if a["outcome"] == "failed"]
    client: str = row["to_value"]["client"]
    return client


def test_x_forwarded_for_counts_only_from_configured_proxies(tmp_path: Path) -> None:
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    env = {"REHAB_ROBOT": "disabled", "REHAB_SECRET_KEY": secrets.token_urlsafe(48)}
    with running_service(tmp_path / "a", env=env) as url:
        assert _failed_login_client(url, "198.51.100.7") == "127.0.0.1"
    env["REHAB_TRUSTED_PROXIES"] = "127.0.0.1"
    with running_service(tmp_path / "b", env=env) as url:
        assert _failed_login_client(url, "198.51.100.7") == "198.51.100.7"
