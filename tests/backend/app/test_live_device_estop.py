"""The live stream carries the e-stop button on the robot: none configured, released, pressed
(or its wire broken), unreadable; and, on the spawned simulator, that there is none."""

from __future__ import annotations

import json
import time
import uuid
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.app.live import state_message
from backend.app.main import create_app
from backend.app.robot import DeviceEStopState
from backend.app.settings import RobotMode
from tests.backend.app.conftest import add_user, make_settings, new_patient, new_prescription
from tests.backend.app.sessions.helpers import STATE


@pytest.mark.parametrize("button", list(DeviceEStopState))
def test_each_state_of_the_button_reaches_the_stream(button: DeviceEStopState) -> None:
    text = state_message(
        replace(STATE, device_estop=button),
        session_id=uuid.uuid4(),
        session_state="calibrated",
        seq=1,
    )
    assert json.loads(text)["robot"]["device_estop"] == button.value


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = make_settings(
        tmp_path_factory.mktemp("sim"),
        robot=RobotMode.SIM,
        control_rate_hz=250.0,
        sim_tolerate_stalls=True,
    )
    with TestClient(create_app(settings)) as c:
        yield c


def test_the_simulators_stream_says_it_has_no_button(sim: TestClient) -> None:
    h = add_user(sim, "ther_button", "therapist")
    pid = new_patient(sim, h)
    rx = new_prescription(sim, h, pid)
    sid = sim.post(
        f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h
    ).json()["id"]
    r = sim.post(f"/api/sessions/{sid}/calibrate", headers=h)
    assert r.status_code == 200, r.text
    robot: dict[str, Any] | None = None
    deadline = time.monotonic() + 30.0
    with sim.websocket_connect(f"/api/sessions/{sid}/live", headers=h) as ws:
        while robot is None and time.monotonic() < deadline:
            robot = ws.receive_json()["robot"]
    assert robot is not None
    assert robot["device_estop"] == "not_configured"
