"""Recover in place, through the real service on the simulated arm (the control process
spawned as in production): an e-stop during a running exercise stops the session, which is
acknowledged, armed and resumed with the same id and one recording (the stop and the stretch
without motion in it); the lease lost still aborts; a second session for the same patient
ends the idle one; a session without samples offers no export."""

from __future__ import annotations

import csv
import io
import time
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.app.main import create_app
from backend.app.settings import RobotMode
from tests.backend.app.conftest import add_user, make_settings, new_patient, new_prescription
from tests.backend.app.test_exercises_api import REACH

DEADLINE_S = 60.0
"""Generous: the machine may be busy; every wait ends as soon as its condition holds."""


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = make_settings(
        tmp_path_factory.mktemp("recover"),
        robot=RobotMode.SIM,
        lease_timeout_s=30.0,
        # the control process's own watchdog at 5 s: a busy machine must not starve it
        control_heartbeat_period_s=0.5,
        control_rate_hz=250.0,
        sim_tolerate_stalls=True,
        clinic_min_singularity_margin_rad=0.02,
    )
    with TestClient(create_app(settings)) as c:
        yield c


def _post(c: TestClient, h: dict[str, str], path: str, **kw: Any) -> dict[str, Any]:
    r = c.post(path, headers=h, **kw)
    assert r.status_code in (200, 201), r.text
    out: dict[str, Any] = r.json()
    return out


def _new_session(c: TestClient, h: dict[str, str], pid: str | None = None) -> tuple[str, str]:
    pid = pid or new_patient(c, h)
    rx = new_prescription(c, h, pid)
    s = _post(c, h, f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]})
    return pid, str(s["id"])


def _wait(cond: Any, what: str) -> Any:
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        time.sleep(0.05)
    raise AssertionError(f"not within {DEADLINE_S:.0f} s: {what}")


def _calibrate(c: TestClient, h: dict[str, str], base: str) -> None:
    """Calibrate once the control process let the previous session's lease run out (its
    watchdog is 5 s here: longer than the service waits for the lease)."""
    robot = c.app.state.ctx.robot  # type: ignore[attr-defined]
    _wait(lambda: not robot.latest().lease_held, "the previous session's lease ran out")
    _post(c, h, f"{base}/calibrate")


def _flush(c: TestClient) -> None:
    c.app.state.ctx.sessions.flush_writes()  # type: ignore[attr-defined]


def _samples(c: TestClient, h: dict[str, str], base: str) -> int:
    _flush(c)
    return int(c.get(base, headers=h).json()["recording_samples"])


def test_an_estop_in_a_running_exercise_stops_and_the_same_session_resumes(
    sim: TestClient,
) -> None:
    c = sim
    h = add_user(c, "ther_recover", "therapist")
    _pid, sid = _new_session(c, h)
    base = f"/api/sessions/{sid}"
    _calibrate(c, h, base)
    for action in ("recover", "arm", "start"):
        _post(c, h, f"{base}/{action}")
    _post(c, h, f"{base}/exercise", json=REACH)
    _wait(lambda: _samples(c, h, base) > 200, "samples recorded before the e-stop")

    s = _post(c, h, f"{base}/estop")
    assert (s["id"], s["state"], s["stop_reason"], s["stops"]) == (
        sid,
        "stopped",
        "e-stop by ther_recover",
        1,
    )
    assert s["holds_robot"]
    assert not s["needs_calibration"]
    runs = c.get(f"{base}/exercises", headers=h).json()
    assert runs[0]["ended_at"] is not None
    assert "e-stop" in runs[0]["end_reason"]  # closed by the control process or the service
    # motion is over, the session and its recording go on
    robot = c.app.state.ctx.robot  # type: ignore[attr-defined]
    assert not robot.latest().armed
    r = c.post(f"{base}/arm", headers=h)
    assert r.status_code == 409
    assert "stopped" in r.json()["detail"]
    time.sleep(0.5)  # a stretch without motion, recorded

    assert _post(c, h, f"{base}/recover")["state"] == "calibrated"
    assert _post(c, h, f"{base}/arm")["state"] == "armed"
    s = _post(c, h, f"{base}/resume")
    assert (s["id"], s["state"]) == (sid, "running")
    n_at_resume = _samples(c, h, base)
    _wait(lambda: _samples(c, h, base) > n_at_resume + 200, "samples recorded after the resume")
    assert c.get(base, headers=h).json()["state"] == "running"  # no second stop meanwhile
    assert _post(c, h, f"{base}/end")["state"] == "ended"

    meta = c.get(f"{base}/recording/metadata", headers=h).json()
    events = meta["events"]
    service = [e for e in events if e["source"] == "service"]
    kinds = [e["kind"] for e in service if e["kind"] != "exercise"]
    assert kinds[-5:] == ["stopped", "recover", "arm", "resume", "end"], kinds
    t_stop = next(e["t_monotonic_s"] for e in service if e["kind"] == "stopped")
    t_resume = next(e["t_monotonic_s"] for e in service if e["kind"] == "resume")
    assert t_stop < t_resume  # the transitions carry their (service) time, in order
    assert any(
        e["source"] == "control" and e["kind"] == "fault" and "e-stop" in e["message"]
        for e in events
    )

    text = c.get(f"{base}/recording.csv", headers=h).text
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) == meta["session"]["recording_samples"]
    cycles = [int(r["cycle"]) for r in rows]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # one recording, no loss

    def armed(r: dict[str, str]) -> bool:
        return r["armed"] in ("1", "True", "true")

    # Motion, the gap, motion again: the runs of armed/disarmed cycles in the one recording
    # (the cycles' own order, not their time stamps: the simulator's clock is its cycles).
    stretches: list[tuple[bool, int]] = []
    for r in rows:
        a = armed(r)
        if stretches and stretches[-1][0] == a:
            stretches[-1] = (a, stretches[-1][1] + 1)
        else:
            stretches.append((a, 1))
    while stretches and not stretches[0][0]:  # calibrated, not yet armed
        stretches.pop(0)
    while stretches and not stretches[-1][0]:  # "end" disarmed
        stretches.pop()
    assert [a for a, _ in stretches] == [True, False, True], stretches
    assert stretches[1][1] >= 10, stretches  # the 0.5 s without motion, recorded


def test_the_lease_lost_still_aborts_a_stopped_session(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_lost", "therapist")
    _pid, sid = _new_session(c, h)
    base = f"/api/sessions/{sid}"
    _calibrate(c, h, base)
    for action in ("recover", "arm"):
        _post(c, h, f"{base}/{action}")
    assert _post(c, h, f"{base}/estop")["state"] == "stopped"
    c.app.state.ctx.sessions.machine.current.lease_expires_s = time.monotonic() - 0.01  # type: ignore[attr-defined]
    s = _wait(
        lambda: (r := c.get(base, headers=h).json())["state"] == "aborted" and r,
        "the stopped session aborted when its lease ran out",
    )
    assert s["abort_reason"].startswith("control lease lost")
    assert not s["holds_robot"]


def test_a_second_session_for_the_patient_ends_the_idle_one(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_twice", "therapist")
    pid, first = _new_session(c, h)
    _pid, second = _new_session(c, h, pid)
    s1 = c.get(f"/api/sessions/{first}", headers=h).json()
    assert (s1["state"], s1["end_reason"]) == ("ended", f"replaced by the new session {second}")
    assert c.get(f"/api/sessions/{second}", headers=h).json()["state"] == "created"
    other_pid, other = _new_session(c, h)  # another patient's idle session stays
    assert c.get(f"/api/sessions/{second}", headers=h).json()["state"] == "created"
    assert other_pid != pid
    assert c.get(f"/api/sessions/{other}", headers=h).json()["state"] == "created"


def test_a_session_without_samples_says_so_and_offers_no_export(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_empty", "therapist")
    _pid, sid = _new_session(c, h)
    s = c.get(f"/api/sessions/{sid}", headers=h).json()
    assert (s["has_recording"], s["recording_samples"]) == (False, 0)
    for path in ("recording.csv", "measures", "fhir"):
        r = c.get(f"/api/sessions/{sid}/{path}", headers=h)
        assert r.status_code == 409, (path, r.text)
        assert r.json()["detail"].startswith("no recording yet"), r.text
    assert c.get(f"/api/sessions/{sid}/recording/metadata", headers=h).status_code == 200


def test_the_next_session_takes_the_robot_as_soon_as_the_last_one_ends(sim: TestClient) -> None:
    """Ending a session gives the control lease back: the next session calibrates at once
    (before, it was refused until the control process's own heartbeat watchdog ran out).
    While a session holds the robot, another's calibrate names the patient, not an id."""
    c = sim
    h = add_user(c, "ther_next", "therapist")
    _pid, first = _new_session(c, h)
    _calibrate(c, h, f"/api/sessions/{first}")
    for action in ("recover", "arm"):
        _post(c, h, f"/api/sessions/{first}/{action}")
    code = c.get(f"/api/patients/{_pid}", headers=h).json()["code"]
    _pid2, second = _new_session(c, h)
    r = c.post(f"/api/sessions/{second}/calibrate", headers=h)
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert f"in use by the session of patient {code}: end that session first" in detail, detail
    assert first not in detail
    _post(c, h, f"/api/sessions/{first}/end")
    _post(c, h, f"/api/sessions/{second}/calibrate")  # at once: no wait for a watchdog
    assert c.get(f"/api/sessions/{second}", headers=h).json()["holds_robot"] is True
    _post(c, h, f"/api/sessions/{second}/end")
