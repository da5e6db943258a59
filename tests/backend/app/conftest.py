"""Fixtures of the service tests: settings in a temporary data folder, both databases, users.

PostgreSQL: ``REHAB_TEST_POSTGRES_URL`` (a server URL whose user may CREATE DATABASE; ``.ci/run``
starts one on loopback). Each test gets a fresh database. Under ``CI=true`` a missing URL fails
the PostgreSQL tests instead of skipping them.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url

from backend.app.main import create_app
from backend.app.settings import RobotMode, Settings

ADMIN_PASSWORD = "admin-password-for-tests"
PASSWORD = "a-long-test-password"
FAST_HASH: dict[str, Any] = {"argon2_time_cost": 1, "argon2_memory_kib": 1024}


def postgres_server_url() -> str:
    url = os.environ.get("REHAB_TEST_POSTGRES_URL")
    if not url:
        if os.environ.get("CI") == "true":
            pytest.fail("CI=true but REHAB_TEST_POSTGRES_URL is not set: PostgreSQL tests must run")
        pytest.skip("REHAB_TEST_POSTGRES_URL not set (CI sets it; see .ci/run)")
    return url


@pytest.fixture
def postgres_url() -> Iterator[str]:
    """A fresh, empty PostgreSQL database (dropped afterwards)."""
    server = make_url(postgres_server_url())
    name = "rehab_test_" + secrets.token_hex(4)
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    with admin.connect() as c:
        c.execute(text(f'CREATE DATABASE "{name}"'))
    try:
        yield server.set(database=name).render_as_string(hide_password=False)
    finally:
        with admin.connect() as c:
            c.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """Both backends: SQLite in a temporary folder, PostgreSQL from the environment."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'rehab.sqlite3'}"
    url: str = request.getfixturevalue("postgres_url")
    return url


def make_settings(tmp_path: Path, **kw: Any) -> Settings:
    base: dict[str, Any] = {
        "data_dir": tmp_path,
        "robot": RobotMode.DISABLED,
        "gate_enabled": False,  # the e-stop gate has tests of its own (test_gate.py)
        "secret_key": secrets.token_urlsafe(48),
        "admin_password": ADMIN_PASSWORD,
        "login_attempts_per_minute": 1000,
        **FAST_HASH,
    }
    base.update(kw)
    return Settings(**base)


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return make_settings(tmp_path)


@pytest.fixture
def client(settings: Settings) -> Iterator[TestClient]:
    """The app with the robot disabled, on SQLite."""
    with TestClient(create_app(settings)) as c:
        yield c


def login(c: TestClient, username: str, password: str = PASSWORD) -> dict[str, str]:
    r = c.post("/api/auth/token", data={"username": username, "password": password})
    assert r.status_code == 200, r.text
    return {"Authorization": f"Bearer {r.json()['access_token']}"}


def admin_headers(c: TestClient) -> dict[str, str]:
    return login(c, "admin", ADMIN_PASSWORD)


def add_user(c: TestClient, username: str, role: str) -> dict[str, str]:
    """Create a user (as the admin) and return their auth headers."""
    r = c.post(
        "/api/users",
        json={"username": username, "password": PASSWORD, "role": role},
        headers=admin_headers(c),
    )
    assert r.status_code == 201, r.text
    return login(c, username)


PRESCRIPTION: dict[str, Any] = {
    "q_rad": [0.5235987755982988, 0.5235987755982988],
    "kx_n_per_m": 800.0,
    "ky_n_per_m": 800.0,
    "displacement_m": [0.0, 0.02],
    "method": "hybrid",
    "activate": True,
}


def new_patient(c: TestClient, h: dict[str, str], **kw: Any) -> str:
    r = c.post("/api/patients", json={"affected_side": "left", "notes": "n", **kw}, headers=h)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def new_prescription(c: TestClient, h: dict[str, str], pid: str, **kw: Any) -> dict[str, Any]:
    r = c.post(f"/api/patients/{pid}/prescriptions", json={**PRESCRIPTION, **kw}, headers=h)
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out
