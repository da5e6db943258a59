"""The e-stop gate (issue 15): its capability, its app's answers, and the real thing: a gate
process beside a real service on the simulated arm stops a running session by itself."""

from __future__ import annotations

import asyncio
import time
import uuid
from collections.abc import Iterator
from typing import Any

import httpx
import jwt
import pytest
from fastapi.testclient import TestClient

from backend.app.main import create_app
from backend.app.settings import RobotMode
from backend.gate import CapabilityError, gate_key, issue_capability, verify_capability
from backend.gate.app import GateApp, GateConfig
from tests.backend.app.conftest import add_user, make_settings, new_patient, new_prescription
from tests.backend.app.test_recover_in_place import _wait
from tests.live_service import free_port

KEY = gate_key("a service secret key for the gate tests")
ORIGIN = "http://127.0.0.1:8000"


class Flag:
    def __init__(self) -> None:
        self.times = 0

    def set(self) -> None:
        self.times += 1


def test_a_capability_names_its_holder_and_nothing_else_passes() -> None:
    uid = uuid.uuid4()
    holder = verify_capability(KEY, issue_capability(KEY, user_id=uid, username="ther_a"))
    assert (holder.user_id, holder.username) == (uid, "ther_a")
    bad = {
        "expired": issue_capability(KEY, user_id=uid, username="x", ttl_s=-10),
        "another key": issue_capability(gate_key("another secret"), user_id=uid, username="x"),
        "a log-in token": jwt.encode({"sub": str(uid), "exp": time.time() + 60}, KEY, "HS256"),
        "unsigned": jwt.encode({"aud": "rehab-estop", "sub": str(uid)}, None, "none"),
        "empty": "",
        "too long": "x" * 2000,
    }
    for what, token in bad.items():
        with pytest.raises(CapabilityError):
            verify_capability(KEY, token)
        assert what  # (named for the failure's report)


def _gate(flag: Flag) -> httpx.AsyncClient:
    app = GateApp(GateConfig("127.0.0.1", 1, KEY, (ORIGIN,)), flag)
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url="http://gate")


def test_the_gate_sets_the_flag_for_a_valid_capability_only() -> None:
    asyncio.run(_the_gate_sets_the_flag_for_a_valid_capability_only())


async def _the_gate_sets_the_flag_for_a_valid_capability_only() -> None:
    flag = Flag()
    token = issue_capability(KEY, user_id=uuid.uuid4(), username="ther_b")
    async with _gate(flag) as c:
        r = await c.post("/gate/estop", content=token, headers={"Origin": ORIGIN})
        assert r.status_code == 200, r.text
        assert r.json() == {"stopped": True}
        assert r.headers["access-control-allow-origin"] == ORIGIN
        assert flag.times == 1
        r = await c.post("/gate/estop", headers={"Authorization": f"Bearer {token}"})
        assert r.status_code == 200, r.text  # a script: the header instead of the body
        assert flag.times == 2

        refused: list[tuple[int, dict[str, Any]]] = [
            (401, {"content": "not a token"}),
            (401, {"content": ""}),
            (413, {"content": "x" * 5000}),
            (403, {"content": token, "headers": {"Origin": "http://evil.example"}}),
        ]
        for status, kw in refused:
            r = await c.post("/gate/estop", **kw)
            assert r.status_code == status, (kw, r.text)
            assert r.json()["detail"], r.text
        assert flag.times == 2  # none of them stopped
        assert "log in again" in (await c.post("/gate/estop", content="x")).json()["detail"]

        r = await c.get("/gate/estop")
        assert (r.status_code, r.headers["allow"]) == (405, "POST")
        r = await c.options("/gate/estop", headers={"Origin": ORIGIN})
        assert r.status_code == 204
        assert r.headers["access-control-allow-methods"] == "POST"
        assert (await c.get("/gate/health")).json() == {"status": "ok"}
        assert (await c.get("/api/robot")).status_code == 404
        assert flag.times == 2


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[TestClient, int]]:
    port = free_port()
    settings = make_settings(
        tmp_path_factory.mktemp("gate"),
        robot=RobotMode.SIM,
        gate_enabled=True,
        gate_port=port,
        lease_timeout_s=30.0,
        control_heartbeat_period_s=0.5,
        control_rate_hz=250.0,
        sim_tolerate_stalls=True,
    )
    with TestClient(create_app(settings)) as c:
        yield c, port


def test_the_gate_process_stops_a_running_session_by_itself(sim: tuple[TestClient, int]) -> None:
    """Only the gate is told: the control process latches the e-stop and goes safe, and the
    service stops the session (resumable in place), as after the route's e-stop."""
    c, port = sim
    h = add_user(c, "ther_gate", "therapist")
    pid = new_patient(c, h)
    rx = new_prescription(c, h, pid)
    sid = c.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    sid.raise_for_status()
    base = f"/api/sessions/{sid.json()['id']}"
    for action in ("calibrate", "recover", "arm", "start"):
        r = c.post(f"{base}/{action}", headers=h)
        assert r.status_code == 200, (action, r.text)
    gate = c.get("/api/robot", headers=h).json()["estop_gate"]
    assert gate is not None
    assert (gate["url"], gate["port"]) == (None, port)

    r = httpx.post(f"http://127.0.0.1:{port}/gate/estop", content=gate["capability"], timeout=30)
    assert r.status_code == 200, r.text

    s = _wait(
        lambda: (s := c.get(base, headers=h).json())["state"] == "stopped" and s,
        "the session stopped by the gate's e-stop",
    )
    assert "e-stop" in s["stop_reason"], s["stop_reason"]
    robot = c.app.state.ctx.robot  # type: ignore[attr-defined]
    st = robot.latest()
    assert not st.armed
    assert any(a.code == "estop" for a in st.alarms), st.alarms
    # the same session goes on once the alarm is acknowledged
    for action in ("recover", "arm", "resume"):
        r = c.post(f"{base}/{action}", headers=h)
        assert r.status_code == 200, (action, r.text)
    assert c.get(base, headers=h).json()["state"] == "running"
    c.post(f"{base}/end", headers=h).raise_for_status()


def test_a_wrong_capability_at_the_gate_changes_nothing(sim: tuple[TestClient, int]) -> None:
    c, port = sim
    r = httpx.post(f"http://127.0.0.1:{port}/gate/estop", content="forged", timeout=30)
    assert r.status_code == 401, r.text
    time.sleep(0.2)  # (a wrong e-stop would latch within a cycle)
    assert not any(a.code == "estop" for a in c.app.state.ctx.robot.latest().alarms)  # type: ignore[attr-defined]
