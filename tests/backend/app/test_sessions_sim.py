"""Sessions on the real simulated control process (spawned, as in production): the state
machine, the lease, the e-stop, the live stream and the recording."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from backend.app.main import create_app
from backend.app.settings import RobotMode
from tests.backend.app.conftest import add_user, make_settings, new_patient, new_prescription


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    tmp = tmp_path_factory.mktemp("sim")
    settings = make_settings(
        tmp,
        robot=RobotMode.SIM,
        lease_timeout_s=1.5,
        control_rate_hz=250.0,
        sim_tolerate_stalls=True,
    )
    with TestClient(create_app(settings)) as c:
        yield c


def _session(c: TestClient, h: dict[str, str]) -> str:
    pid = new_patient(c, h)
    rx = new_prescription(c, h, pid)
    r = c.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    assert r.status_code == 201
    return str(r.json()["id"])


def _act(c: TestClient, h: dict[str, str], sid: str, action: str) -> Any:
    r = c.post(f"/api/sessions/{sid}/{action}", headers=h)
    assert r.status_code in (200, 409), r.text
    return r


def _ready(c: TestClient, h: dict[str, str], sid: str) -> None:
    """calibrate, acknowledge whatever an earlier test latched, arm."""
    assert _act(c, h, sid, "calibrate").json()["state"] == "calibrated"
    assert _act(c, h, sid, "recover").status_code == 200
    r = _act(c, h, sid, "arm")
    assert r.status_code == 200, r.text


def test_full_session_with_live_stream_and_recording(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_full", "therapist")
    sid = _session(c, h)
    r = _act(c, h, sid, "start")
    assert r.status_code == 409
    assert "allowed from: armed" in r.json()["detail"]
    _ready(c, h, sid)
    assert _act(c, h, sid, "arm").status_code == 409  # already armed
    r = _act(c, h, sid, "start")
    assert r.json().get("state") == "running", r.text
    # The stream's rate is a benchmark's figure (benchmarks/service.py), not a test's: here the
    # stream must deliver fresh robot states in order, however slow the machine.
    msgs: list[dict[str, Any]] = []
    deadline = time.monotonic() + 30.0
    with c.websocket_connect(f"/api/sessions/{sid}/live", headers=h) as ws:
        while len(msgs) < 20 and time.monotonic() < deadline:
            msgs.append(ws.receive_json())
    assert len(msgs) == 20, len(msgs)
    seqs = [m["seq"] for m in msgs]
    assert seqs == sorted(seqs), seqs
    assert len(set(seqs)) == len(seqs), seqs
    times = [m["robot"]["t_monotonic_s"] for m in msgs]
    assert times == sorted(times), times  # fresh states, in order
    assert times[-1] > times[0], times
    last = msgs[-1]
    assert last["session_state"] == "running"
    assert last["robot"]["armed"]
    assert last["robot"]["mode"] == "stiffness_hybrid"
    assert len(last["robot"]["q_rad"]) == 2
    assert c.post(f"/api/sessions/{sid}/heartbeat", headers=h).status_code == 200
    assert _act(c, h, sid, "pause").json()["state"] == "paused"
    assert _act(c, h, sid, "resume").json()["state"] == "running"
    for _ in range(3):  # keep the (short, 1.5 s) lease alive while it runs
        c.post(f"/api/sessions/{sid}/heartbeat", headers=h)
        time.sleep(0.4)
    c.post(f"/api/sessions/{sid}/heartbeat", headers=h)
    r = _act(c, h, sid, "end")
    assert r.json()["state"] == "ended", r.text
    c.app.state.ctx.sessions.flush_writes()  # type: ignore[attr-defined]
    s = c.get(f"/api/sessions/{sid}", headers=h).json()
    assert s["recording_chunks"] >= 2
    assert s["recording_samples"] > 100
    csv = c.get(f"/api/sessions/{sid}/recording.csv", headers=h).text.splitlines()
    assert csv[0].startswith("t_monotonic_s,")
    assert ",cycle,q_rad_1," in csv[0]
    assert len(csv) - 1 == s["recording_samples"]
    col = csv[0].split(",").index("cycle")
    cycles = [int(line.split(",")[col]) for line in csv[1:]]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # every cycle, in order
    meta = c.get(f"/api/sessions/{sid}/recording/metadata", headers=h).json()
    kinds = [e["kind"] for e in meta["events"]]
    assert {"calibrate", "arm", "start", "pause", "resume", "end", "armed"} <= set(kinds)
    assert meta["versions"]["robot"] == "simulated"
    assert meta["prescription"]["version"] == 1


def test_lease_loss_sends_the_arm_to_the_safe_state(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_lease", "therapist")
    sid = _session(c, h)
    _ready(c, h, sid)
    # another log-in of the same therapist is not the controlling client
    from tests.backend.app.conftest import login

    other = login(c, "ther_lease")
    assert _act(c, other, sid, "start").status_code == 409
    assert c.post(f"/api/sessions/{sid}/heartbeat", headers=other).status_code == 409
    time.sleep(2.5)  # no heartbeat for longer than the 1.5 s lease
    s = c.get(f"/api/sessions/{sid}", headers=h).json()
    assert s["state"] == "aborted"
    assert "lease" in s["abort_reason"]
    robot = c.app.state.ctx.robot  # type: ignore[attr-defined]
    assert not robot.latest().armed


def test_estop_from_a_viewer_stops_the_session_and_latches(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_estop", "therapist")
    viewer = add_user(c, "res_estop", "researcher")
    sid = _session(c, h)
    _ready(c, h, sid)
    r = c.post(f"/api/sessions/{sid}/estop", headers=viewer)
    assert r.status_code == 200
    assert (r.json()["state"], r.json()["stop_reason"]) == ("stopped", "e-stop by res_estop")
    robot = c.app.state.ctx.robot  # type: ignore[attr-defined]
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline and not robot.latest().alarms:
        time.sleep(0.02)
    st = robot.latest()
    assert not st.armed
    assert any(a.code == "estop" for a in st.alarms)

    # The control process's e-stop is in the stopped session's log and names who pressed it.
    # When the shared flag stopped the arm before the queued command arrived, the first fault
    # says so and one more names the source as soon as the command is in.
    def control_estops() -> list[dict[str, Any]]:
        c.app.state.ctx.sessions.flush_writes()  # type: ignore[attr-defined]
        events = c.get(f"/api/sessions/{sid}/events", headers=h).json()
        return [
            e
            for e in events
            if e["source"] == "control" and e["kind"] == "fault" and "e-stop" in e["message"]
        ]

    deadline = time.monotonic() + 2
    latched = control_estops()
    while time.monotonic() < deadline and not any("res_estop" in e["message"] for e in latched):
        time.sleep(0.02)
        latched = control_estops()
    assert latched, latched
    assert "res_estop" in latched[-1]["message"], latched
    assert len(latched) <= 2, latched
    # the session cannot arm before the e-stop is acknowledged (no automatic resume)
    r = _act(c, h, sid, "arm")
    assert r.status_code == 409
    assert "cannot arm a session that is stopped" in r.json()["detail"]
    # another e-stop while latched (no second event) answers and changes nothing
    r = c.post(f"/api/sessions/{sid}/estop", headers=h)
    assert r.status_code == 200, r.text
    assert r.json()["stops"] == 1
    assert _act(c, h, sid, "end").status_code in (200, 409)


def test_live_stream_refuses_bad_origin_and_strangers(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_ws", "therapist")
    stranger = add_user(c, "ther_ws2", "therapist")
    sid = _session(c, h)
    for headers in ({}, stranger, {**h, "Origin": "http://evil.example"}):
        c.cookies.clear()
        with (
            pytest.raises(WebSocketDisconnect) as exc,
            c.websocket_connect(f"/api/sessions/{sid}/live", headers=headers) as ws,
        ):
            ws.receive_text()
        assert exc.value.code == 1008
    ok = {**h, "Origin": "http://127.0.0.1:8000"}
    with c.websocket_connect(f"/api/sessions/{sid}/live", headers=ok) as ws:
        assert ws.receive_json()["controls_robot"] is False  # not holding the robot


def test_estop_reaches_the_arm_while_the_thread_pool_is_exhausted(sim: TestClient) -> None:
    """Every thread of the pool busy (a service under load): the session e-stop of the
    controlling therapist is still sent at once, from the event loop; its answer follows when
    a thread is free."""
    import threading

    import anyio.to_thread

    c = sim
    h = add_user(c, "ther_pool", "therapist")
    sid = _session(c, h)
    _ready(c, h, sid)
    assert c.post(f"/api/sessions/{sid}/heartbeat", headers=h).status_code == 200  # cached
    robot = c.app.state.ctx.robot  # type: ignore[attr-defined]
    assert robot.latest().armed
    portal = c.portal
    assert portal is not None

    async def hold() -> tuple[Any, list[object]]:
        limiter = anyio.to_thread.current_default_thread_limiter()
        borrowers = [object() for _ in range(int(limiter.total_tokens))]
        for b in borrowers:
            await limiter.acquire_on_behalf_of(b)
        return limiter, borrowers

    limiter, borrowers = portal.call(hold)
    answer: list[Any] = []
    caller = threading.Thread(
        target=lambda: answer.append(c.post(f"/api/sessions/{sid}/estop", headers=h))
    )
    try:
        caller.start()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and robot.latest().armed:
            time.sleep(0.01)
        st = robot.latest()
        assert not st.armed
        assert any(a.code == "estop" for a in st.alarms)
        assert not answer  # the rest of the request waits for a thread
    finally:

        def release() -> None:
            for b in borrowers:
                limiter.release_on_behalf_of(b)

        portal.call(release)
        caller.join(10)
    assert answer, answer
    assert answer[0].status_code == 200, answer
    assert answer[0].json()["state"] == "stopped"
    assert _act(c, h, sid, "recover").status_code in (200, 409)
    assert _act(c, h, sid, "end").status_code in (200, 409)
