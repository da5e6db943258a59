"""A real service for tests: ``python -m backend`` (the README's run command's process) on a
free 127.0.0.1 port, with the simulated arm, a temporary data folder and cheap password
hashing; the given accounts are created through the admin. The service runs in its own
process group and ends with the test process (:mod:`tests.processes`)."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import httpx

from tests.processes import end_service, spawn_service

ROOT = Path(__file__).resolve().parents[1]
ADMIN_PASSWORD = "admin-password-for-tests"


def free_port() -> int:
    """A free TCP port on 127.0.0.1."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _service_env(
    port: int, data_dir: Path, admin_password: str | None, env: dict[str, str] | None
) -> dict[str, str]:
    """The service's environment: this one's, plus the test settings and ``env``."""
    full_env = {
        **os.environ,
        "REHAB_PORT": str(port),
        "REHAB_GATE_PORT": str(free_port()),  # the e-stop gate: a free port of its own
        "REHAB_DATA_DIR": str(data_dir),
        "REHAB_ADMIN_PASSWORD": ADMIN_PASSWORD,
        "REHAB_SIM_TOLERATE_STALLS": "true",  # a loaded test machine misses deadlines
        # Deadlines for a loaded machine (browser, service and control process share two cores
        # with whatever else runs): the page's lease and the service's watchdog in the control
        # process get room; the tests of the lease itself set their own short one.
        "REHAB_LEASE_TIMEOUT_S": "30",
        "REHAB_CONTROL_HEARTBEAT_PERIOD_S": "0.5",
        "REHAB_ARGON2_MEMORY_KIB": "8192",
        "REHAB_ARGON2_TIME_COST": "1",
        **(env or {}),
    }
    if admin_password is None:
        full_env.pop("REHAB_ADMIN_PASSWORD", None)
    else:
        full_env["REHAB_ADMIN_PASSWORD"] = admin_password
    return full_env


@contextmanager
def running_service(
    data_dir: Path,
    *,
    users: Sequence[tuple[str, str, str]] = (),
    env: dict[str, str] | None = None,
    start_timeout_s: float = 240.0,
    admin_password: str | None = ADMIN_PASSWORD,
) -> Iterator[str]:
    """Start the service, create ``users`` ((name, password, role)), yield its base URL; stop
    it afterwards. The service's log is ``data_dir / "service.log"``. ``admin_password`` None:
    the first start prints a random one (into the log), which must be changed at first log-in
    (no ``users`` then)."""
    if users and admin_password is None:
        raise ValueError("creating users needs the admin password")
    port = free_port()
    full_env = _service_env(port, data_dir, admin_password, env)
    log = data_dir / "service.log"
    with open(log, "wb") as log_f:
        proc = spawn_service(env=full_env, cwd=ROOT, stdout=log_f, stderr=log_f)
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + start_timeout_s
        while True:
            try:
                if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if proc.poll() is not None:
                raise RuntimeError(f"the service exited:\n{log.read_text()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the service did not start:\n{log.read_text()}")
            time.sleep(0.2)
        if users and admin_password is not None:
            with httpx.Client(base_url=f"{url}/api", timeout=30) as c:
                r = c.post("/auth/token", data={"username": "admin", "password": admin_password})
                r.raise_for_status()
                auth = {"Authorization": f"Bearer {r.json()['access_token']}"}
                for name, password, role in users:
                    r = c.post(
                        "/users",
                        json={"username": name, "password": password, "role": role},
                        headers=auth,
                    )
                    r.raise_for_status()
        yield url
    finally:
        end_service(proc)
