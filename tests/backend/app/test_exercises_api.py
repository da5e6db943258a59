"""Exercises through the real service on the simulated arm (the control process spawned as in
production): an assist-as-needed reach performed by the virtual patient, its events and
adaptations, the live stream, stop / pause / end, the measures and progress of two sessions,
and every refused request with nothing written."""

from __future__ import annotations

import csv
import io
import json
import math
import re
import time
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from backend.app.db import Database
from backend.app.db.models import AuditEntry, ExerciseRun, SessionOutcome
from backend.app.main import create_app
from backend.app.settings import RobotMode
from backend.outcomes import UCUM_SYSTEM
from tests.backend.app.conftest import (
    add_user,
    admin_headers,
    login,
    make_settings,
    new_patient,
    new_prescription,
)

REACH: dict[str, Any] = {
    "kind": "reach",
    "mode": "assist_as_needed",
    "centre_m": None,
    "n_targets": 4,
    "distance_m": 0.06,
    "movement_time_s": 1.0,
    "hold_s": 0.3,
    "rest_s": 0.3,
    "repetitions": 1,
    "lead_in_s": 1.0,
    # below the cap, so the assistance adapts whether the patient succeeds or not
    "assistance": {"k_scale_initial": 0.6},
    "virtual_patient": {"weakness": 0.5, "reaction_time_s": 0.25, "seed": 1},
}

#: A target the service's check accepts with the low clinic singularity margin of this module
#: (0.02 rad) but the control process refuses (its own margin is 10°): r = 0.5135 m.
NEAR_SINGULAR = {
    **REACH,
    "centre_m": [0.1968, 0.4447],
    "n_targets": 1,
    "virtual_patient": None,
}


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    tmp = tmp_path_factory.mktemp("sim-exercises")
    settings = make_settings(
        tmp,
        robot=RobotMode.SIM,
        lease_timeout_s=30.0,
        control_rate_hz=250.0,
        sim_tolerate_stalls=True,
        viewer=False,
        clinic_min_singularity_margin_rad=0.02,
    )
    with TestClient(create_app(settings)) as c:
        yield c


def _db(c: TestClient) -> Database:
    db: Database = c.app.state.ctx.db  # type: ignore[attr-defined]
    return db


def _count(c: TestClient, model: Any, **where: Any) -> int:
    with _db(c).reader() as s:
        q = select(func.count()).select_from(model)
        for k, v in where.items():
            q = q.where(getattr(model, k) == v)
        return int(s.scalar(q) or 0)


def _session(c: TestClient, h: dict[str, str], **patient: Any) -> tuple[str, str]:
    pid = new_patient(c, h, **patient)
    rx = new_prescription(c, h, pid)
    r = c.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    assert r.status_code == 201, r.text
    return pid, str(r.json()["id"])


def _act(c: TestClient, h: dict[str, str], sid: str, action: str) -> dict[str, Any]:
    r = c.post(f"/api/sessions/{sid}/{action}", headers=h)
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def _running(c: TestClient, h: dict[str, str], sid: str) -> None:
    for action in ("calibrate", "recover", "arm", "start"):
        _act(c, h, sid, action)


def _home(c: TestClient, h: dict[str, str]) -> None:
    """Bring the arm back to the prescription's reference pose (30°, 30°): a plain session
    whose spring pulls it there, ended after a moment."""
    _pid, sid = _session(c, h)
    _running(c, h, sid)
    time.sleep(1.5)
    _act(c, h, sid, "end")


def _exercises(c: TestClient, h: dict[str, str], sid: str) -> list[dict[str, Any]]:
    r = c.get(f"/api/sessions/{sid}/exercises", headers=h)
    assert r.status_code == 200, r.text
    out: list[dict[str, Any]] = r.json()
    return out


def _wait(c: TestClient, h: dict[str, str], sid: str, done: Any, timeout_s: float) -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        last = _exercises(c, h, sid)[-1]
        if done(last):
            return last
        time.sleep(0.25)
    raise AssertionError(f"timed out: {last}")


def _audit(c: TestClient, action: str) -> list[dict[str, Any]]:
    r = c.get(f"/api/audit?action={action}", headers=admin_headers(c))
    assert r.status_code == 200
    out: list[dict[str, Any]] = r.json()
    return out


def test_assist_as_needed_reach_with_a_virtual_patient_measures_and_progress(
    sim: TestClient,
) -> None:
    c = sim
    h = add_user(c, "ther_ex", "therapist")
    pid, sid = _session(c, h)
    _running(c, h, sid)

    # --- session 1: the whole exercise, performed by the virtual patient
    r = c.post(f"/api/sessions/{sid}/exercise", json=REACH, headers=h)
    assert r.status_code == 201, r.text
    ex = r.json()
    assert ex["spec"]["kind"] == "reach"
    assert ex["spec"]["mode"] == "assist_as_needed"
    assert ex["spec"]["distance_m"] == 0.06
    assert len(ex["spec"]["centre_m"]) == 2
    assert len(ex["geometry"]["targets_m"]) == 4
    assert ex["geometry"]["n_trials"] == 8
    for target in ex["geometry"]["targets_m"]:  # 6 cm around the prescription's endpoint
        assert math.dist(target, ex["spec"]["centre_m"]) == pytest.approx(0.06)
    assert ex["virtual_patient"]["weakness"] == 0.5
    assert ex["started_by"] == "ther_ex"
    assert ex["ended_at"] is None
    assert ex["status"] is not None
    assert ex["status"]["virtual_patient"] is True
    assert ex["status"]["n_trials"] == 8

    # a second exercise while one runs is refused, nothing written
    n_runs = _count(c, ExerciseRun)
    r = c.post(f"/api/sessions/{sid}/exercise", json=REACH, headers=h)
    assert r.status_code == 409
    assert "already running" in r.json()["detail"]
    assert _count(c, ExerciseRun) == n_runs

    # the live stream carries the exercise's status
    with c.websocket_connect(f"/api/sessions/{sid}/live", headers=h) as ws:
        msg = ws.receive_json()
        for _ in range(5):
            msg = ws.receive_json()
    live = msg["exercise"]
    assert live["kind"] == "reach"
    assert live["mode"] == "assist_as_needed"
    assert {"p_ref_m", "p_cue_m", "k_scale", "assisted", "trial_index", "finished"} <= set(live)
    assert 0.0 <= live["k_scale"] <= 1.0
    assert len(live["p_ref_m"]) == 2

    done = _wait(c, h, sid, lambda e: e["ended_at"] is not None, timeout_s=60)
    assert done["end_reason"] == "exercise finished"
    assert done["status"] is None
    assert done["trials_ended"] == 8
    assert 0 <= done["trials_succeeded"] <= 8
    assert done["mean_k_scale"] is not None
    assert 0.0 < done["mean_k_scale"] <= 1.0

    # measures of a running session are computed on the fly (not stored yet)
    r = c.get(f"/api/sessions/{sid}/measures", headers=h)
    assert r.status_code == 200
    assert r.json()["cached"] is False
    assert _count(c, SessionOutcome) == 0

    # the events: the control process's trials and every adaptation, the service's start/end
    events = c.get(f"/api/sessions/{sid}/events", headers=h).json()
    control = [e["message"] for e in events if e["source"] == "control" and e["kind"] == "exercise"]
    assert control[0].startswith("exercise started: reach, assist_as_needed, 8 trials")
    ended = re.compile(r"^trial \d+ (succeeded|did not succeed): ")
    assert sum(bool(ended.match(m)) for m in control) == 8, control
    adaptations = [m for m in control if m.startswith("assistance adapted after trial")]
    assert adaptations, control
    assert all("of the prescription" in m for m in adaptations), control  # the scale in words
    service = [e["message"] for e in events if e["source"] == "service" and e["kind"] == "exercise"]
    assert service[0].startswith("exercise started by ther_ex: reach, 4 targets")
    assert service[-1].startswith("exercise ended: exercise finished")
    started = [a for a in _audit(c, "exercise.start") if a["actor"] == "ther_ex"]
    assert len(started) == 1
    assert started[0]["patient_id"] == pid
    assert started[0]["to_value"]["virtual_patient"] is True

    _act(c, h, sid, "end")
    c.app.state.ctx.sessions.flush_outcomes()  # type: ignore[attr-defined]
    assert _count(c, SessionOutcome, session_id=uuid.UUID(sid)) == 1
    m1 = c.get(f"/api/sessions/{sid}/measures", headers=h).json()
    assert m1["cached"] is True  # low-passed on a time grid
    assert m1["segmentation_version"] == "3"
    values = {v["measure"]: v for v in m1["values"]}
    assert values["n_movements"]["value"] == 8 == len(m1["movements"])
    assert [mv["trial_index"] for mv in m1["movements"]] == list(range(8))
    for mv in m1["movements"]:
        assert 0.2 < mv["movement_time_s"] < 3.0, mv
        assert -0.5 < mv["reaction_time_s"] < 2.0, mv
        assert 0.0 <= mv["assisted_share"] <= 1.0
        assert mv["endpoint_error_m"] < 0.03  # the hand got near every target
    # Smooth reaches after the 10 Hz low-pass (raw encoder positions gave ~40 false peaks and
    # 3-5x the peak speed): the virtual patient moves at ~0.1 m/s mean.
    peaks = sorted(mv["n_speed_peaks"] for mv in m1["movements"])
    assert peaks[len(peaks) // 2] <= 4, peaks
    assert all(mv["peak_speed_m_per_s"] < 0.4 for mv in m1["movements"]), m1["movements"]
    assert values["workspace_area_cm2"]["unit"] == "cm2"
    assert values["workspace_area_cm2"]["value"]
    assert values["movement_time_s"]["unit"] == "s"
    assert values["movement_time_s"]["label"]
    assert 0.0 <= m1["assisted_share"] <= 1.0
    assert 0.0 < m1["mean_k_scale"] <= 1.0

    # --- session 2 of the same patient: stop, HOLD, pause/resume, end during an exercise
    rx = c.get(f"/api/patients/{pid}/prescriptions", headers=h).json()[-1]
    r = c.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    sid2 = r.json()["id"]
    _running(c, h, sid2)
    weaker = {**REACH, "virtual_patient": {**REACH["virtual_patient"], "weakness": 0.3}}
    assert c.post(f"/api/sessions/{sid2}/exercise", json=weaker, headers=h).status_code == 201
    _wait(c, h, sid2, lambda e: (e["status"] or {}).get("trials_ended", 0) >= 4, timeout_s=40)
    r = c.post(f"/api/sessions/{sid2}/exercise/stop", headers=h)
    assert r.status_code == 200, r.text
    stopped = r.json()
    assert stopped["end_reason"] == "stopped by ther_ex"
    assert stopped["ended_at"]
    assert stopped["trials_ended"] >= 4
    assert stopped["status"] is None
    r = c.post(f"/api/sessions/{sid2}/exercise/stop", headers=h)
    assert r.status_code == 409
    assert "no exercise" in r.json()["detail"]
    # after a stop the spring glides back to the reference point: the next one may start
    trace = {"kind": "trace", "mode": "passive", "path": "circle", "size_m": 0.03, "lead_in_s": 0.5}
    r = c.post(f"/api/sessions/{sid2}/exercise", json=trace, headers=h)
    assert r.status_code == 201, r.text
    time.sleep(0.5)
    _act(c, h, sid2, "pause")  # pausing ends it (HOLD); resuming renders the prescription
    _act(c, h, sid2, "resume")
    r = c.post(f"/api/sessions/{sid2}/exercise", json=trace, headers=h)
    assert r.status_code == 201, r.text
    assert len(r.json()["geometry"]["paths_m"]) == 1
    time.sleep(1.0)
    _act(c, h, sid2, "end")
    runs = _exercises(c, h, sid2)
    assert [e["end_reason"] for e in runs] == [
        "stopped by ther_ex",
        "session paused by ther_ex",
        "session ended by ther_ex",
    ]
    c.app.state.ctx.sessions.flush_outcomes()  # type: ignore[attr-defined]
    m2 = c.get(f"/api/sessions/{sid2}/measures", headers=h).json()
    assert m2["cached"] is True
    assert len(m2["movements"]) >= 4

    # --- progress over the two sessions, with the assistance beside every trend
    r = c.get(f"/api/patients/{pid}/progress", headers=h)
    assert r.status_code == 200, r.text
    prog = r.json()
    assert [s["session_id"] for s in prog["sessions"]] == [sid, sid2]
    assert all(0.0 < s["mean_k_scale"] <= 1.0 for s in prog["sessions"])
    trends = {t["measure"]: t for t in prog["trends"]}
    mt = trends["movement_time_s"]
    assert mt["n"] == 2
    assert mt["slope_per_session"] is not None
    assert mt["unit"] == "s"
    assert mt["mean_k_scale_slope_per_session"] is not None
    assert isinstance(mt["gain_with_more_help"], bool)
    assert trends["workspace_area_cm2"]["unit"] == "cm2"

    r = c.get(f"/api/patients/{pid}/progress.csv", headers=h)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/csv")
    assert "attachment" in r.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(r.text)))
    patient = c.get(f"/api/patients/{pid}", headers=h).json()
    assert [row["session_id"] for row in rows] == [sid, sid2]
    assert all(row["patient_id"] == patient["code"] for row in rows)
    assert float(rows[0]["movement_time_s"]) == pytest.approx(values["movement_time_s"]["value"])

    r = c.get(f"/api/sessions/{sid}/fhir", headers=h)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("application/fhir+json")
    bundle = json.loads(r.text)
    assert bundle["resourceType"] == "Bundle"
    assert bundle["type"] == "collection"
    obs = [e["resource"] for e in bundle["entry"]]
    assert obs
    assert all(o["resourceType"] == "Observation" for o in obs)
    assert {o["subject"]["reference"] for o in obs} == {f"Patient/{patient['code']}"}
    assert all(o["valueQuantity"]["system"] == UCUM_SYSTEM for o in obs)
    units = {o["code"]["coding"][0]["code"]: o["valueQuantity"]["code"] for o in obs}
    assert units["movement-time"] == "s"
    assert units["workspace-area"] == "cm2"
    assert len(_audit(c, "outcomes.export")) >= 2


def test_bad_requests_are_refused_and_write_nothing(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_bad", "therapist")
    stranger = add_user(c, "ther_bad2", "therapist")
    researcher = add_user(c, "res_bad", "researcher")
    # the patient's workspace: a narrow box around the prescription's pose (30°, 30°), where
    # the arm must be to arm
    _home(c, h)
    caps = {"q_min_rad": [0.42, 0.42], "q_max_rad": [0.63, 0.63]}
    _pid, sid = _session(c, h, caps=caps)
    url = f"/api/sessions/{sid}/exercise"
    admin = admin_headers(c)
    before = (_count(c, ExerciseRun), _count(c, AuditEntry))

    def refused(body: Any, headers: dict[str, str], status: int, text: str = "") -> None:
        r = c.post(url, json=body, headers=headers)
        assert r.status_code == status, (body, r.text)
        if text:
            assert text in json.dumps(r.json()["detail"]), r.text

    refused(REACH, h, 409, "running session")  # created, not running
    refused(REACH, researcher, 403)
    refused(REACH, admin, 403)
    refused(REACH, stranger, 404)  # another therapist's session (audited as a denial)
    denials = _count(c, AuditEntry) - before[1]
    assert denials == 1
    _running(c, h, sid)
    other = login(c, "ther_bad")  # the same therapist, another log-in: not the lease holder
    before = (_count(c, ExerciseRun), _count(c, AuditEntry))
    for bad in (
        {**REACH, "kind": "dance"},
        {**REACH, "n_targets": True},
        {**REACH, "n_targets": 0},
        {**REACH, "distance_m": False},
        {**REACH, "distance_m": "0.06"},
        {**REACH, "centre_m": [0.1]},
        {**REACH, "assistance": {"k_scale_min": 0.9, "k_scale_max": 0.5}},
        {**REACH, "virtual_patient": {"weakness": 2.0}},
        {**REACH, "unknown": 1},
    ):
        refused(bad, h, 422)
    r = c.post(
        url,
        content=json.dumps({**REACH, "distance_m": math.nan}),
        headers={**h, "content-type": "application/json"},
    )
    assert r.status_code == 422
    refused({**REACH, "distance_m": 0.06}, h, 422, "outside the workspace")  # patient caps
    refused({**REACH, "centre_m": [1.5, 1.5]}, h, 422, "outside the workspace")
    refused({**REACH, "distance_m": 0.01, "movement_time_s": 0.01}, h, 422, "speed limit")
    refused({**REACH, "distance_m": 0.01}, other, 409, "lease")
    robot = c.app.state.ctx.robot  # type: ignore[attr-defined]
    robot.simulated = False  # as on the real arm
    try:
        refused({**REACH, "distance_m": 0.01}, h, 422, "simulated arm")
    finally:
        robot.simulated = True
    r = c.post(f"/api/sessions/{sid}/exercise/stop", headers=h)
    assert r.status_code == 409
    assert "no exercise" in r.json()["detail"]
    assert (_count(c, ExerciseRun), _count(c, AuditEntry)) == before
    assert c.get(f"/api/sessions/{sid}/measures", headers=h).status_code == 409
    assert c.get(f"/api/sessions/{sid}/fhir", headers=h).status_code == 409
    _act(c, h, sid, "end")


def test_a_refusal_of_the_control_process_is_a_409_with_its_reason(sim: TestClient) -> None:
    c = sim
    h = add_user(c, "ther_rej", "therapist")
    _pid, sid = _session(c, h)
    _running(c, h, sid)
    before = (_count(c, ExerciseRun), _count(c, AuditEntry))
    r = c.post(f"/api/sessions/{sid}/exercise", json=NEAR_SINGULAR, headers=h)
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert "refused" in detail
    assert detail.startswith("the robot refused the exercise: "), detail  # no class name
    assert "outside the workspace" in detail
    assert (_count(c, ExerciseRun), _count(c, AuditEntry)) == before
    assert _exercises(c, h, sid) == []
    # the session runs on: a good exercise starts, and ending the session closes it
    ok = {**REACH, "distance_m": 0.03, "virtual_patient": None}
    assert c.post(f"/api/sessions/{sid}/exercise", json=ok, headers=h).status_code == 201
    _act(c, h, sid, "pause")
    assert _exercises(c, h, sid)[0]["end_reason"] == "session paused by ther_rej"
    _act(c, h, sid, "end")


def test_a_refusal_is_matched_by_its_command_id_and_its_reason_reaches_the_409(
    sim: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The control process's refusal answers the StartExercise the service sent (its id), with
    an enum reason; the caller gets that reason on the error and the person the message."""
    from backend.app.robot import CommandId, Refusal
    from backend.app.sessions import CommandRefusedError

    c = sim
    ctx = c.app.state.ctx  # type: ignore[attr-defined]
    h = add_user(c, "ther_corr", "therapist")
    _pid, sid = _session(c, h)
    _running(c, h, sid)
    sent: list[CommandId] = []
    raised: list[Exception] = []
    send, start = ctx.robot.start_exercise, ctx.sessions.start_exercise

    def sending(*args: Any) -> CommandId:
        sent.append(send(*args))
        return sent[-1]

    def starting(*args: Any, **kw: Any) -> Any:
        try:
            return start(*args, **kw)
        except Exception as exc:
            raised.append(exc)
            raise

    monkeypatch.setattr(ctx.robot, "start_exercise", sending)
    monkeypatch.setattr(ctx.sessions, "start_exercise", starting)
    r = c.post(f"/api/sessions/{sid}/exercise", json=NEAR_SINGULAR, headers=h)
    assert r.status_code == 409, r.text
    (exc,) = raised
    assert isinstance(exc, CommandRefusedError)
    assert exc.refusal is Refusal.INVALID_EXERCISE
    assert exc.command_id == sent[0]
    assert r.json()["detail"] == str(exc)  # the human message, as the control process said it
    assert "outside the workspace" in str(exc)
    monkeypatch.undo()
    _act(c, h, sid, "end")
