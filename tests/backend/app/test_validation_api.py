"""The validation experiment through the REST API: start a small run on the simulated rig,
watch its progress, read its results and report; cancel and resume; bad input and conflicts."""

from __future__ import annotations

import math
import time
from typing import Any

from fastapi.testclient import TestClient

from tests.backend.app.conftest import add_user

SMALL = {
    "preset": "ideal",
    "method": "hybrid",
    "poses_rad": [[math.radians(30), math.radians(30)]],
    "axes": ["y"],
    "stiffnesses_n_per_m": [1500.0],
    "step_m": 0.01,
    "cycles": 1,
}


def _wait(c: TestClient, h: dict[str, str], run_id: str, done: set[str]) -> dict[str, Any]:
    deadline = time.monotonic() + 240
    while True:
        r = c.get(f"/api/validation/runs/{run_id}", headers=h)
        assert r.status_code == 200, r.text
        body: dict[str, Any] = r.json()
        if body["status"] in done:
            return body
        assert time.monotonic() < deadline, body
        time.sleep(0.3)


def test_a_small_run_completes_with_a_report(client: TestClient) -> None:
    h = add_user(client, "researcher1", "researcher")  # researchers may run simulations
    r = client.post("/api/validation/runs", json=SMALL, headers=h)
    assert r.status_code == 202, r.text
    run = r.json()
    assert run["status"] == "running"
    assert run["protocol"]["method"] == "hybrid"
    # one run at a time
    again = client.post("/api/validation/runs", json=SMALL, headers=h)
    assert again.status_code == 409
    assert "one validation run at a time" in again.text
    done = _wait(client, h, run["id"], {"complete", "incomplete", "failed"})
    assert done["status"] == "complete", done
    assert done["progress"]["stops_done"] == done["progress"]["stops_total"] > 0
    report = client.get(f"/api/validation/runs/{run['id']}/report", headers=h)
    assert report.status_code == 200
    assert report.headers["content-type"].startswith("text/html")
    assert "data:image/png;base64," in report.text
    listed = client.get("/api/validation/runs", headers=h).json()
    assert [x["id"] for x in listed] == [run["id"]]
    # nothing to resume, nothing to cancel
    assert client.post(f"/api/validation/runs/{run['id']}/resume", headers=h).status_code == 409
    assert client.post(f"/api/validation/runs/{run['id']}/cancel", headers=h).status_code == 409


def test_cancel_keeps_the_run_resumable(client: TestClient) -> None:
    h = add_user(client, "therapist1", "therapist")
    body = {**SMALL, "stiffnesses_n_per_m": [500.0, 1000.0, 1500.0], "step_m": 0.002}
    run = client.post("/api/validation/runs", json=body, headers=h).json()
    _wait_progress(client, h, run["id"])
    r = client.post(f"/api/validation/runs/{run['id']}/cancel", headers=h)
    assert r.status_code == 202, r.text
    stopped = _wait(client, h, run["id"], {"cancelled", "complete", "failed"})
    assert stopped["status"] == "cancelled", stopped
    r = client.post(f"/api/validation/runs/{run['id']}/resume", headers=h)
    assert r.status_code == 202
    assert r.json()["status"] == "running"
    client.post(f"/api/validation/runs/{run['id']}/cancel", headers=h)
    _wait(client, h, run["id"], {"cancelled", "complete", "failed"})


def _wait_progress(c: TestClient, h: dict[str, str], run_id: str) -> None:
    deadline = time.monotonic() + 120
    while not c.get(f"/api/validation/runs/{run_id}", headers=h).json()["progress"]:
        assert time.monotonic() < deadline
        time.sleep(0.2)


def test_bad_input_and_unknown_runs(client: TestClient) -> None:
    h = add_user(client, "therapist2", "therapist")
    for bad, fragment in (
        ({"stiffnesses_n_per_m": [True]}, "valid number"),
        ({"stiffnesses_n_per_m": [-5.0]}, "greater than 0"),
        ({"axes": ["z"]}, "'x' or 'y'"),
        ({"cycles": 0}, "greater than or equal to 1"),
        ({"preset": "magic"}, "'ideal' or 'nonideal'"),
        ({"extra": 1}, "Extra inputs"),
    ):
        r = client.post("/api/validation/runs", json={**SMALL, **bad}, headers=h)
        assert r.status_code == 422, (bad, r.text)
        assert fragment in r.text, (bad, r.text)
    assert client.get("/api/validation/runs/nope", headers=h).status_code == 404
    client.cookies.clear()  # the log-ins above left the browser cookie
    assert client.get("/api/validation/runs").status_code == 401


def _zombie_or_running(pid: int) -> bool:
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False  # collected
    return state != "X"


def test_a_cancelled_run_leaves_no_zombie(client: TestClient) -> None:
    """Issue 15, finding 13: the run's process is collected once it ends."""
    h = add_user(client, "researcher4", "researcher")
    body = {**SMALL, "stiffnesses_n_per_m": [500.0, 1000.0, 1500.0], "step_m": 0.002}
    run = client.post("/api/validation/runs", json=body, headers=h).json()
    active = client.app.state.ctx.validation._active  # type: ignore[attr-defined]
    pid = active[1].pid
    _wait_progress(client, h, run["id"])
    assert client.post(f"/api/validation/runs/{run['id']}/cancel", headers=h).status_code == 202
    assert _wait(client, h, run["id"], {"cancelled", "complete", "failed"})["status"] in (
        "cancelled",
        "complete",
    )
    deadline = time.monotonic() + 60
    while _zombie_or_running(pid):
        assert time.monotonic() < deadline, f"process {pid} was not collected"
        time.sleep(0.2)
