"""The patient's workspace recorded by hand (issue 16, item 2): its geometry, the pose route
(hand position on the table <-> joint angles), recording it in a real session on the simulated
arm, and exercises and prescriptions refused outside it with the reason in cm."""

from __future__ import annotations

import io
import math
import re
import uuid
from collections.abc import Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient
from pypdf import PdfReader

from backend.app.db.models import PatientWorkspace, User
from backend.app.main import create_app
from backend.app.settings import RobotMode
from backend.app.workspace import Region, WorkspaceRecordingError, region_from_samples
from tests.backend.app.conftest import (
    PRESCRIPTION,
    add_user,
    make_settings,
    new_patient,
    new_prescription,
)
from tests.backend.app.test_exercises_api import REACH
from tests.backend.app.test_recover_in_place import _post, _wait

P0_M = (0.1182, 0.3453)  # the hand at the default reference pose (30°, 30°)


def _circle(centre: tuple[float, float], r_m: float, n: int = 200) -> np.ndarray:
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return np.column_stack([centre[0] + r_m * np.cos(t), centre[1] + r_m * np.sin(t)])


def test_the_region_is_the_hull_and_says_how_far_outside_in_cm() -> None:
    rng = np.random.default_rng(3)
    inside = P0_M + rng.uniform(-0.05, 0.05, size=(500, 2))  # a 10 cm square, filled
    region = region_from_samples(np.vstack([inside, [[np.nan, 0.2]]]))
    assert 0.0085 < region.area_m2 <= 0.0100
    assert region.contains(P0_M)
    assert region.outside_by_m(P0_M) == 0.0
    why = region.refusal("a target", (P0_M[0] + 0.08, P0_M[1]))
    assert why is not None
    assert why.startswith("a target at (19.8, 34.5) cm lies 3.")
    assert "cm outside the patient's recorded workspace" in why
    assert region.refusal("a target", (P0_M[0] + 0.052, P0_M[1])) is None  # within 5 mm
    pts = np.array([P0_M, (P0_M[0], P0_M[1] + 0.2)])
    assert "lies 15." in (region.first_refusal("the path", pts) or "")
    assert region.first_refusal("the path", pts[:1]) is None


def test_too_little_recorded_is_refused_with_what_to_do() -> None:
    with pytest.raises(WorkspaceRecordingError, match="only 10 hand positions"):
        region_from_samples(_circle(P0_M, 0.1, 10))
    with pytest.raises(WorkspaceRecordingError, match="covered only 3 cm²"):
        region_from_samples(_circle(P0_M, 0.01, 1000))


def test_the_pose_route_solves_the_hand_position_both_ways(client: TestClient) -> None:
    q = [math.radians(30.0), math.radians(30.0)]
    fwd = client.post("/api/stiffness/pose", json={"q_rad": q}).json()
    assert fwd["hand_m"] == pytest.approx(P0_M, abs=1e-4)
    back = client.post("/api/stiffness/pose", json={"hand_m": fwd["hand_m"]}).json()
    assert back["q_rad"] == pytest.approx(q, abs=1e-9)
    assert back["singularity_margin_rad"] == pytest.approx(math.pi / 2)
    assert back["within_joint_limits"] is True
    assert back["reach_m"] == pytest.approx([0.035, 0.515])
    r = client.post("/api/stiffness/pose", json={"hand_m": [0.6, 0.0]})
    assert r.status_code == 422
    assert r.json()["detail"] == (
        "the hand at (60.0, 0.0) cm is 60.0 cm from the shoulder; the arm reaches from 3.5 to "
        "51.5 cm"
    )
    r = client.post("/api/stiffness/pose", json={"hand_m": [0.1, 0.3], "q_rad": q})
    assert r.status_code == 422
    assert "one of them" in r.text


def _store_region(c: TestClient, pid: str, polygon: list[list[float]], user: str) -> None:
    db = c.app.state.ctx.db  # type: ignore[attr-defined]
    with db.writer() as s:
        uid = s.query(User).filter(User.username == user).one().id
        s.add(
            PatientWorkspace(
                patient_id=uuid.UUID(pid), version=1, polygon_m=polygon, samples=100, created_by=uid
            )
        )


def test_a_prescription_outside_the_recorded_workspace_is_refused_in_cm(
    client: TestClient,
) -> None:
    c = client
    h = add_user(c, "ther_ws", "therapist")
    pid = new_patient(c, h)
    r = c.get(f"/api/patients/{pid}/workspace", headers=h)
    assert r.status_code == 404
    assert r.json()["detail"].startswith("no workspace is recorded for this patient yet")
    new_prescription(c, h, pid)  # no workspace: anything in reach goes
    early = c.post(
        f"/api/patients/{pid}/prescriptions", json={**PRESCRIPTION, "activate": False}, headers=h
    ).json()
    assert early["result"]["feasible"] is True
    # a 6 cm square away from the default reference point
    square = [[0.20, 0.30], [0.26, 0.30], [0.26, 0.36], [0.20, 0.36]]
    _store_region(c, pid, square, "ther_ws")
    w = c.get(f"/api/patients/{pid}/workspace", headers=h).json()
    assert (w["version"], w["samples"], w["created_by"]) == (1, 100, "ther_ws")
    assert w["area_m2"] == pytest.approx(0.0036)
    r = c.post(f"/api/patients/{pid}/prescriptions", json=PRESCRIPTION, headers=h)
    assert r.status_code in (409, 422), r.text
    body = r.text
    assert "the hand's reference point at (11.8, 34.5) cm lies 8.2 cm outside" in body, body
    # a draft saved before the workspace was recorded is checked again when activated
    r = c.post(f"/api/prescriptions/{early['id']}/activate", headers=h)
    assert r.status_code == 409, r.text
    assert "the patient's workspace was recorded after it was saved" in r.text
    assert "lies 8.2 cm outside" in r.text
    draft = c.post(
        f"/api/patients/{pid}/prescriptions", json={**PRESCRIPTION, "activate": False}, headers=h
    ).json()
    assert draft["result"]["feasible"] is False
    # the same stiffness with the hand inside the region: accepted
    q = c.post("/api/stiffness/pose", json={"hand_m": [0.23, 0.33]}, headers=h).json()["q_rad"]
    new_prescription(c, h, pid, q_rad=q)
    assert [x["version"] for x in c.get(f"/api/patients/{pid}/workspaces", headers=h).json()] == [1]
    # a prescription active before the workspace was recorded starts no session outside it
    pid2 = new_patient(c, h)
    old_rx = new_prescription(c, h, pid2)
    _store_region(c, pid2, square, "ther_ws")
    r = c.post(f"/api/patients/{pid2}/sessions", json={"prescription_id": old_rx["id"]}, headers=h)
    assert r.status_code == 409, r.text
    assert "the prescription's hand position at (11.8, 34.5) cm lies 8.2 cm outside" in r.text
    assert "save a new version with the hand inside it" in r.text
    # the progress report shows it
    r = c.get(f"/api/patients/{pid}/report.pdf", headers=h)
    assert r.status_code == 200, r.text[:300]
    text = " ".join(p.extract_text() for p in PdfReader(io.BytesIO(r.content)).pages)
    assert re.search(r"Recorded workspace: version 1 of \d{4}-\d\d-\d\d, 36 cm²", text), text


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    settings = make_settings(
        tmp_path_factory.mktemp("workspace"),
        robot=RobotMode.SIM,
        lease_timeout_s=30.0,
        control_heartbeat_period_s=0.5,
        control_rate_hz=250.0,
        sim_tolerate_stalls=True,
        clinic_min_singularity_margin_rad=0.02,
    )
    with TestClient(create_app(settings)) as c:
        yield c


def test_a_workspace_recorded_in_a_session_places_the_exercises(sim: TestClient) -> None:
    """The hand moves (a reach exercise with the simulated patient); recorded meanwhile, it
    becomes version 1; an exercise reaching beyond it is then refused with the reason in cm,
    one inside it runs."""
    c = sim
    h = add_user(c, "ther_rec", "therapist")
    pid = new_patient(c, h)
    rx = new_prescription(c, h, pid)
    sid = _post(c, h, f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]})["id"]
    base = f"/api/sessions/{sid}"
    r = c.post(f"{base}/workspace/record", headers=h)
    assert r.status_code == 409, r.text  # not holding the robot yet
    for action in ("calibrate", "recover", "arm", "start"):
        _post(c, h, f"{base}/{action}")
    r = c.post(f"{base}/workspace/save", headers=h)
    assert (r.status_code, r.json()["detail"]) == (409, "start recording the workspace first")
    _post(c, h, f"{base}/workspace/record")
    _post(c, h, f"{base}/exercise", json={**REACH, "distance_m": 0.1})
    _wait(
        lambda: c.get(f"{base}/exercises", headers=h).json()[-1]["ended_at"] is not None,
        "the reach exercise ended",
    )
    w = _post(c, h, f"{base}/workspace/save")
    assert w["version"] == 1
    assert w["session_id"] == sid
    assert w["samples"] > 100
    region = Region.of(w["polygon_m"])
    assert region.area_m2 > 0.005  # the hand went some 10 cm each way
    assert region.contains(P0_M)
    far = {**REACH, "distance_m": 0.15, "movement_time_s": 2.0, "virtual_patient": None}
    r = c.post(f"{base}/exercise", json=far, headers=h)
    assert r.status_code == 422, r.text
    assert "cm outside the patient's recorded workspace" in r.json()["detail"], r.text
    audit = c.app.state.ctx.db  # type: ignore[attr-defined]
    with audit.reader() as s:
        from backend.app.db.models import AuditEntry

        rows = s.query(AuditEntry).filter(AuditEntry.action == "patient.workspace").all()
        assert [r.to_value["version"] for r in rows] == [1]
    _post(c, h, f"{base}/end")
