"""The control process is supervised: a real ``kill -9`` of it in a running service
(``python -m backend``, simulated arm). The session that held it is aborted naming the cause,
``/api/health`` and the compose healthcheck fail with the reason while it is down, the live
stream marks the state stale, a new control process is started and a new session calibrates
and arms on it; repeated kills back off; the control process ends when its service is killed.

Every wait is on a condition with a generous deadline (a loaded machine is slow); how fast
this happens is measured by ``benchmarks/supervision.py``.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import httpx
import pytest
import yaml  # type: ignore[import-untyped]  # (schemathesis brings PyYAML)
from websockets.sync.client import ClientConnection, connect

from backend.gate.app import PROCESS_NAME
from tests.backend.app.conftest import PRESCRIPTION
from tests.live_service import ROOT, free_port, running_service
from tests.processes import children, end_service, spawn_service

pytestmark = pytest.mark.timeout(900)  # real services and restarts on a loaded machine

PASSWORD = "therapist-password-1"
DEADLINE_S = 120.0
"""A new control process takes 2-20 s to start on a loaded 2-core machine."""

T = TypeVar("T")


def wait_for(what: str, probe: Callable[[], T | None], deadline_s: float = DEADLINE_S) -> T:
    """Call ``probe`` until it returns something other than None or False."""
    end = time.monotonic() + deadline_s
    while True:
        got = probe()
        if got is not None and got is not False:
            return got
        if time.monotonic() > end:
            raise AssertionError(f"not within {deadline_s:.0f} s: {what}")
        time.sleep(0.05)


def control_pid(service_pid: int) -> int | None:
    """The service's control process (its spawned child, not the resource tracker)."""
    for pid in children(service_pid):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        if b"spawn_main" in cmd and not _is_gate(pid):
            return pid
    return None


def _is_gate(pid: int) -> bool:
    """The e-stop gate, the service's other spawned child (it names itself)."""
    try:
        return Path(f"/proc/{pid}/comm").read_bytes().strip() == PROCESS_NAME
    except OSError:
        return False


def service_pid(url: str) -> int:
    port = url.rsplit(":", 1)[1]
    for pid in children(os.getpid()):
        try:
            env = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"REHAB_PORT={port}".encode() in env:
            return pid
    raise AssertionError("the service process was not found")


class Client:
    """The therapist's REST client."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.http = httpx.Client(base_url=url, timeout=30)
        r = self.http.post("/api/auth/token", data={"username": "ther", "password": PASSWORD})
        r.raise_for_status()
        self.headers = {"Authorization": f"Bearer {r.json()['access_token']}"}
        r = self.http.post("/api/patients", json={"affected_side": "left"}, headers=self.headers)
        r.raise_for_status()
        self.patient = r.json()["id"]
        r = self.http.post(
            f"/api/patients/{self.patient}/prescriptions", json=PRESCRIPTION, headers=self.headers
        )
        r.raise_for_status()
        self.rx = r.json()["id"]

    def post(self, path: str) -> httpx.Response:
        return self.http.post(path, headers=self.headers)

    def get(self, path: str) -> Any:
        r = self.http.get(path, headers=self.headers)
        r.raise_for_status()
        return r.json()

    def new_session(self) -> str:
        r = self.http.post(
            f"/api/patients/{self.patient}/sessions",
            json={"prescription_id": self.rx},
            headers=self.headers,
        )
        r.raise_for_status()
        return str(r.json()["id"])

    def run(self, sid: str, actions: tuple[str, ...]) -> None:
        for action in actions:
            r = self.post(f"/api/sessions/{sid}/{action}")
            assert r.status_code == 200, (action, r.text)

    def live(self, sid: str) -> ClientConnection:
        return connect(
            f"ws{self.url[4:]}/api/sessions/{sid}/live",
            additional_headers=self.headers,
            open_timeout=30,
        )


@pytest.fixture
def service(tmp_path: Path) -> Iterator[tuple[str, Client]]:
    env = {"REHAB_CONTROL_RESTART_DELAY_S": "3", "REHAB_CONTROL_RESTART_DELAY_MAX_S": "3"}
    with running_service(
        tmp_path, users=[("ther", PASSWORD, "therapist")], env=env, start_timeout_s=300
    ) as url:
        yield url, Client(url)


def healthcheck_exit_code(url: str) -> int:
    """Run the compose file's healthcheck command against ``url`` (the port replaced)."""
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    test = compose["services"]["service"]["healthcheck"]["test"]
    assert test[:2] == ["CMD", "python"], test
    argv = [sys.executable, *(a.replace("http://127.0.0.1:8000", url) for a in test[2:])]
    assert any(url in a for a in argv), argv
    return subprocess.run(argv, capture_output=True, timeout=60, check=False).returncode


def test_kill_9_of_the_control_process_aborts_degrades_restarts_and_recovers(
    service: tuple[str, Client],
) -> None:
    url, c = service
    pid = service_pid(url)
    assert healthcheck_exit_code(url) == 0
    h = httpx.get(f"{url}/api/health").json()
    assert h["status"] == "ok"
    assert h["robot"]["state"] == "ok"

    sid = c.new_session()
    c.run(sid, ("calibrate", "recover", "arm", "start"))
    first = wait_for("the control process", lambda: control_pid(pid))
    with c.live(sid) as ws:
        msg = json.loads(ws.recv(timeout=30))
        assert msg["robot"]["armed"] is True
        assert msg["robot"]["stale"] is False
        assert msg["robot_link"]["up"] is True

        os.kill(first, signal.SIGKILL)

        # the live stream: the last state, stale, not armed, the link down with its reason
        def stale() -> dict[str, Any] | None:
            m = json.loads(ws.recv(timeout=30))
            return m if m["robot"] is not None and m["robot"]["stale"] else None

        m = wait_for("a stale state on the live stream", stale)
        assert m["robot"]["armed"] is False
        assert m["robot_link"]["up"] is False
        assert "killed by signal 9" in m["robot_link"]["reason"]
        assert any(a["code"] == "control_process_lost" for a in m["robot"]["alarms"])

    # health: 503 with the reason; the compose healthcheck fails on it
    body = wait_for("health degraded", lambda: health_if(url, 503))
    assert body["status"] == "degraded"
    assert "killed by signal 9" in body["reason"]
    assert body["robot"]["failures"] == 1
    assert healthcheck_exit_code(url) != 0

    # the session: aborted with the cause, recorded as an event
    s = wait_for("session aborted", lambda: session_if(c, sid, "aborted"))
    assert "killed by signal 9" in s["abort_reason"]
    assert "calibrate again" in s["abort_reason"]
    events = c.get(f"/api/sessions/{sid}/events")
    assert any(e["kind"] == "aborted" and "killed by signal 9" in e["message"] for e in events)

    # the e-stop while it is down: an answer in words, not a bare 503
    r = c.post("/api/robot/estop")
    if r.status_code == 503:  # (unless the new process is already up: then it is sent)
        assert "control process" in r.json()["detail"]
        assert "never arms by itself" in r.json()["detail"]

    # a new control process, and the service healthy again
    h = wait_for("health ok again", lambda: health_if(url, 200))
    assert h["robot"]["restarts"] == 1
    assert healthcheck_exit_code(url) == 0
    second = wait_for("a new control process", lambda: control_pid(pid))
    assert second != first

    # the normal path: a new session calibrates, acknowledges the latched alarm and arms
    sid2 = c.new_session()
    c.run(sid2, ("calibrate",))
    with c.live(sid2) as ws:

        def fresh() -> dict[str, Any] | None:
            m = json.loads(ws.recv(timeout=30))
            return m if m["robot"] is not None and not m["robot"]["stale"] else None

        m = wait_for("the new process's state", fresh)
        assert m["robot"]["armed"] is False
        assert any(a["code"] == "control_process_lost" for a in m["robot"]["alarms"])
    r = c.post(f"/api/sessions/{sid2}/arm")
    assert r.status_code == 409
    assert "acknowledge" in r.json()["detail"]
    c.run(sid2, ("recover", "arm", "start"))
    assert c.get(f"/api/sessions/{sid2}")["state"] == "running"
    c.run(sid2, ("end",))


def test_a_control_process_that_keeps_dying_is_restarted_with_back_off(tmp_path: Path) -> None:
    env = {
        "REHAB_CONTROL_RESTART_DELAY_S": "1",
        "REHAB_CONTROL_RESTART_DELAY_MAX_S": "4",
        "REHAB_CONTROL_STABLE_S": "600",
    }
    with running_service(
        tmp_path, users=[("ther", PASSWORD, "therapist")], env=env, start_timeout_s=300
    ) as url:
        pid = service_pid(url)
        seen: list[int] = []
        for failures, delay_s in ((1, 1.0), (2, 2.0), (3, 4.0), (4, 4.0)):
            victim = wait_for("a new control process", lambda: new_control_pid(pid, seen))
            seen.append(victim)
            os.kill(victim, signal.SIGKILL)
            t_kill = time.monotonic()
            body = wait_for(
                "health backing off", functools.partial(health_if, url, 503, failures=failures)
            )
            assert f"after {failures} failure" in body["reason"], body
            wait_for("restarted", lambda: health_if(url, 200))
            # the back-off is a lower bound on the restart, whatever the machine's speed
            assert time.monotonic() - t_kill >= delay_s
        assert httpx.get(f"{url}/api/health").json()["robot"]["restarts"] == 4


def test_the_control_process_ends_when_its_service_is_killed(tmp_path: Path) -> None:
    env = {
        **os.environ,
        "REHAB_DATA_DIR": str(tmp_path),
        "REHAB_ADMIN_PASSWORD": "admin-password-for-tests",
        "REHAB_ARGON2_MEMORY_KIB": "8192",
        "REHAB_ARGON2_TIME_COST": "1",
    }
    port = str(free_port())
    log = open(tmp_path / "service.log", "wb")  # noqa: SIM115
    proc = spawn_service(["--port", port], env=env, cwd=ROOT, stdout=log, stderr=log)
    try:
        wait_for(
            "the service",
            lambda: _health_ok(f"http://127.0.0.1:{port}"),
            deadline_s=300,
        )
        child = wait_for("the control process", lambda: control_pid(proc.pid))
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        wait_for(
            "the control process gone",
            lambda: not Path(f"/proc/{child}").exists() or _zombie(child),
        )
    finally:
        end_service(proc)
        log.close()
    assert (
        "the service process ended: stopping the control loop"
        in (tmp_path / "service.log").read_text()
    )


def health_if(url: str, code: int, *, failures: int | None = None) -> dict[str, Any] | None:
    """The health answer if it has status ``code`` (and ``failures``), else None."""
    r = httpx.get(f"{url}/api/health", timeout=10)
    body: dict[str, Any] = r.json()
    if r.status_code != code or (failures is not None and body["robot"]["failures"] != failures):
        return None
    return body


def session_if(c: Client, sid: str, state: str) -> dict[str, Any] | None:
    s: dict[str, Any] = c.get(f"/api/sessions/{sid}")
    return s if s["state"] == state else None


def new_control_pid(service: int, seen: list[int]) -> int | None:
    pid = control_pid(service)
    return None if pid is None or pid in seen else pid


def _health_ok(url: str) -> bool:
    try:
        return httpx.get(f"{url}/api/health", timeout=2).status_code == 200
    except httpx.TransportError:
        return False


def _zombie(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
    except OSError:
        return True
