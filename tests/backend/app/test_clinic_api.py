"""Session notes, therapy plans, dose and the PDF progress report through the real routes, on
SQLite and PostgreSQL (robot disabled: recordings are written as the session manager writes
them, as in test_outcomes_api, so the dose has known answers)."""

from __future__ import annotations

import datetime as dt
import io
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from pydantic import SecretStr
from pypdf import PdfReader

from backend.app.db.models import ExerciseRun, TherapySession
from backend.app.main import create_app
from backend.outcomes import SEGMENTATION_V3
from tests.backend.app.conftest import add_user, make_settings, new_patient, new_prescription
from tests.backend.app.test_outcomes_api import (
    FS_HZ,
    REACH_SPEC,
    _db,
    _end,
    _mj_speed_crossings_s,
    _reach_recording,
    _record,
    _session,
)

DURATION_S = 1.0


@pytest.fixture
def app(tmp_path: Path, database_url: str) -> Iterator[TestClient]:
    settings = make_settings(tmp_path, database_url=SecretStr(database_url))
    with TestClient(create_app(settings)) as c:
        yield c


def _audit(c: TestClient, action: str) -> list[dict[str, Any]]:
    admin = c.post(
        "/api/auth/token", data={"username": "admin", "password": "admin-password-for-tests"}
    )
    h = {"Authorization": f"Bearer {admin.json()['access_token']}"}
    out: list[dict[str, Any]] = c.get(f"/api/audit?action={action}", headers=h).json()
    return out


def _ended_reach_session(c: TestClient, h: dict[str, str], pid: str, t0_s: float) -> str:
    sid = _session(c, h, pid)
    _record(c, h, sid, REACH_SPEC, _reach_recording(DURATION_S, 0.8, t0_s=t0_s))
    _end(c, h, sid)
    return sid


def test_a_session_note_is_written_audited_without_its_text_and_kept_from_others(
    app: TestClient,
) -> None:
    c = app
    h = add_user(c, "ther_n", "therapist")
    other = add_user(c, "ther_o", "therapist")
    researcher = add_user(c, "res_n", "researcher")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)
    sid = _session(c, h, pid)
    assert c.get(f"/api/sessions/{sid}/note", headers=h).json()["text"] == ""

    text = "Tired today; shoulder pain at the far targets."
    r = c.put(f"/api/sessions/{sid}/note", json={"text": text}, headers=h)
    assert r.status_code == 200, r.text
    assert r.json()["updated_by"] == "ther_n"
    assert c.get(f"/api/sessions/{sid}/note", headers=h).json()["text"] == text
    r = c.put(f"/api/sessions/{sid}/note", json={"text": text + " Better after rest."}, headers=h)
    assert r.json()["text"].endswith("Better after rest.")
    listed = c.get(f"/api/patients/{pid}/notes", headers=h).json()
    assert [n["session_id"] for n in listed] == [sid]

    entries = _audit(c, "session.note")
    assert [e["from_value"]["note"] for e in entries][-2:] in (["empty", "set"], ["set", "empty"])
    assert all(e["to_value"]["note"] == "changed" for e in entries)
    assert all("shoulder" not in str(e) for e in entries)  # never the text itself

    # another therapist: not found (as for the session); a researcher: no free text
    assert c.get(f"/api/sessions/{sid}/note", headers=other).status_code == 404
    assert c.put(f"/api/sessions/{sid}/note", json={"text": "x"}, headers=other).status_code == 404
    assert c.get(f"/api/sessions/{sid}/note", headers=researcher).status_code == 403
    assert c.get(f"/api/patients/{pid}/notes", headers=researcher).status_code == 403
    assert (
        c.put(f"/api/sessions/{sid}/note", json={"text": "x"}, headers=researcher).status_code
        == 403
    )
    # too long: 422, nothing changed
    assert (
        c.put(f"/api/sessions/{sid}/note", json={"text": "x" * 4001}, headers=h).status_code == 422
    )
    assert c.get(f"/api/sessions/{sid}/note", headers=h).json()["text"].startswith("Tired")
    # an empty text removes it
    assert c.put(f"/api/sessions/{sid}/note", json={"text": "  "}, headers=h).json()["text"] == ""
    assert c.get(f"/api/patients/{pid}/notes", headers=h).json() == []


PLAN: dict[str, Any] = {
    "name": "Reaching, week 1",
    "items": [
        {
            "exercise": {
                "kind": "reach",
                "mode": "assist_as_needed",
                "n_targets": 2,
                "distance_m": 0.06,
            },
            "blocks": 2,
        },
        {"exercise": {"kind": "free_exploration", "mode": "active", "duration_s": 30.0}},
    ],
}


def _tag(c: TestClient, sid: str, plan_id: str, version: int, item: int) -> None:
    """Mark the session's runs as blocks of a plan item, closed with all trials ended."""
    with _db(c).writer() as s:
        for run in s.query(ExerciseRun).filter(ExerciseRun.session_id == uuid.UUID(sid)):
            run.plan_id, run.plan_version, run.plan_item = uuid.UUID(plan_id), version, item
            run.ended_at = run.started_at + dt.timedelta(seconds=10)


def test_plans_are_versioned_audited_and_their_progress_counts_completed_blocks(
    app: TestClient,
) -> None:
    c = app
    h = add_user(c, "ther_p", "therapist")
    researcher = add_user(c, "res_p", "researcher")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)

    bad = {
        "name": "x",
        "items": [{"exercise": {"kind": "reach", "mode": "active", "distance_m": 0.5}}],
    }
    assert c.post(f"/api/patients/{pid}/plans", json=bad, headers=h).status_code == 422
    vp = {
        "name": "x",
        "items": [
            {"exercise": {"kind": "reach", "mode": "active", "virtual_patient": {"weakness": 0.5}}}
        ],
    }
    r = c.post(f"/api/patients/{pid}/plans", json=vp, headers=h)
    assert r.status_code == 422
    assert "virtual patient" in r.text
    assert c.post(f"/api/patients/{pid}/plans", json=PLAN, headers=researcher).status_code == 403
    assert c.get(f"/api/patients/{pid}/plans", headers=h).json() == []

    r = c.post(f"/api/patients/{pid}/plans", json=PLAN, headers=h)
    assert r.status_code == 201, r.text
    plan = r.json()
    assert plan["version"] == 1
    assert plan["items"][0]["description"] == (
        "Reach to 2 targets 6 cm away, each once, assist-as-needed, help 20–100 %"
    )
    assert plan["items"][1]["description"].startswith("Free exploration for 30 s, active")
    assert [p["id"] for p in c.get(f"/api/patients/{pid}/plans", headers=researcher).json()] == [
        plan["id"]
    ]

    sid = _session(c, h, pid)
    progress = c.get(f"/api/sessions/{sid}/plan", headers=h).json()
    assert progress["next_item"] == 0
    assert [i["done_in_session"] for i in progress["items"]] == [0, 0]
    # "next in plan" needs a running session: 409, nothing started
    r = c.post(f"/api/sessions/{sid}/plan/next", json={"plan_id": plan["id"]}, headers=h)
    assert r.status_code == 409
    assert "running session" in r.json()["detail"]

    # a completed block of item 0 (its run ended with all its trials), then a session with
    # the whole plan would need 2 + 1: not yet
    _record(c, h, sid, REACH_SPEC, _reach_recording(DURATION_S, 0.8, t0_s=1000.0))
    _tag(c, sid, plan["id"], 1, 0)
    progress = c.get(f"/api/sessions/{sid}/plan", headers=h).json()
    assert [i["done_in_session"] for i in progress["items"]] == [1, 0]
    assert [i["done_overall"] for i in progress["items"]] == [1, 0]
    assert progress["next_item"] == 0
    assert progress["sessions_completed"] == 0

    # a new version: the old version's blocks no longer count against the changed items
    r = c.put(f"/api/plans/{plan['id']}", json={**PLAN, "name": "Reaching, week 2"}, headers=h)
    assert r.status_code == 200
    assert r.json()["version"] == 2
    progress = c.get(f"/api/sessions/{sid}/plan", headers=h).json()
    assert progress["plan"]["name"] == "Reaching, week 2"
    assert [i["done_in_session"] for i in progress["items"]] == [0, 0]

    r = c.post(f"/api/plans/{plan['id']}/archive", headers=h)
    assert r.json()["archived"] is True
    assert c.get(f"/api/sessions/{sid}/plan", headers=h).json() is None  # no active plan
    r = c.post(f"/api/sessions/{sid}/plan/next", json={"plan_id": plan["id"]}, headers=h)
    assert r.status_code == 409
    assert "archived" in r.json()["detail"]
    actions = [
        e["action"]
        for e in _audit(c, "plan.create") + _audit(c, "plan.update") + _audit(c, "plan.archive")
    ]
    assert sorted(actions) == ["plan.archive", "plan.create", "plan.update"]


def test_dose_has_the_known_answers_per_session_kind_and_week(app: TestClient) -> None:
    c = app
    h = add_user(c, "ther_d", "therapist")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)
    sid1 = _ended_reach_session(c, h, pid, t0_s=1000.0)
    sid2 = _ended_reach_session(c, h, pid, t0_s=2000.0)
    empty = _session(c, h, pid)  # no exercise: a zero dose
    assert c.get(f"/api/sessions/{empty}/dose", headers=h).json()["total"]["runs"] == 0

    d = c.get(f"/api/sessions/{sid1}/dose", headers=h).json()
    on_s, off_s = _mj_speed_crossings_s(DURATION_S, SEGMENTATION_V3.onset_speed_m_per_s)
    total = d["total"]
    assert total["runs"] == 1
    assert total["repetitions"] == 4  # the four ended trials
    # the exercise rows: 0.5 s lead-in and 4 trials of 0.3 + 1.0 + 0.7 s
    assert total["exercise_time_s"] == pytest.approx(8.5, abs=2 / FS_HZ)
    # moving: the four minimum-jerk movements above 2 cm/s
    assert total["active_time_s"] == pytest.approx(4 * (off_s - on_s), abs=8 / FS_HZ)
    # assisted: the second half of each movement
    assert total["assisted_time_s"] == pytest.approx(4 * DURATION_S / 2, abs=4 / FS_HZ)
    assert d["by_kind"][0]["kind"] == "reach"
    assert d["moving_speed_m_per_s"] == 0.02
    assert "2 cm/s" in d["method"]
    assert c.get(f"/api/sessions/{sid1}/dose", headers=h).json()["cached"] is True

    # the second session a week earlier: two ISO weeks
    with _db(c).writer() as s:
        row = s.get(TherapySession, uuid.UUID(sid2))
        assert row is not None
        row.created_at = row.created_at - dt.timedelta(days=7)
        row.started_at = None
    week = c.get(f"/api/patients/{pid}/dose", headers=h).json()
    assert week["total"]["repetitions"] == 8
    assert [w["sessions"] for w in week["by_week"]] == [1, 1]
    assert [w["repetitions"] for w in week["by_week"]] == [4, 4]
    assert len(week["sessions"]) == 2  # ended sessions only
    today = dt.datetime.now(dt.UTC).date()
    ranged = c.get(
        f"/api/patients/{pid}/dose?date_from={today.isoformat()}&date_to={today.isoformat()}",
        headers=h,
    ).json()
    assert [s["session_id"] for s in ranged["sessions"]] == [sid1]
    r = c.get(f"/api/patients/{pid}/dose?date_from=2026-12-10&date_to=2026-12-01", headers=h)
    assert r.status_code == 422


def _pdf_text(content: bytes) -> str:
    reader = PdfReader(io.BytesIO(content))
    return "\n".join(page.extract_text() or "" for page in reader.pages)


def test_the_progress_report_is_a_pdf_with_the_range_dose_measures_and_notes(
    app: TestClient,
) -> None:
    c = app
    h = add_user(c, "ther_r", "therapist")
    researcher = add_user(c, "res_r", "researcher")
    pid = new_patient(c, h)
    code = c.get(f"/api/patients/{pid}", headers=h).json()["code"]
    new_prescription(c, h, pid)
    sid1 = _ended_reach_session(c, h, pid, t0_s=1000.0)
    _ended_reach_session(c, h, pid, t0_s=2000.0)
    note = "Reached further than last week <img src='file:///etc/passwd'>"
    assert c.put(f"/api/sessions/{sid1}/note", json={"text": note}, headers=h).status_code == 200
    today = dt.datetime.now(dt.UTC).date()
    start = today - dt.timedelta(days=30)

    r = c.get(
        f"/api/patients/{pid}/report.pdf?date_from={start.isoformat()}&date_to={today.isoformat()}",
        headers=h,
    )
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf"
    assert r.content.startswith(b"%PDF-")
    assert code in r.headers["content-disposition"]
    text = _pdf_text(r.content)
    flat = " ".join(text.split())
    assert f"patient {code}" in flat
    assert f"Sessions from {start.isoformat()} to {today.isoformat()}" in flat
    assert "8 repetitions" in flat  # the dose: two sessions of 4 ended trials
    assert "Movement time" in flat
    assert "per session" in flat
    assert "v1" in flat
    assert "800 × 800 N/m" in flat
    assert "Reached further than last week <img src='file:///etc/passwd'>" in flat  # as text
    assert "root:" not in flat
    assert _audit(c, "report.export")[-1]["patient_id"] == pid

    # a researcher's report: pseudonymised, without the free text
    r = c.get(f"/api/patients/{pid}/report.pdf", headers=researcher)
    assert r.status_code == 200
    flat = " ".join(_pdf_text(r.content).split())
    assert "Reached further" not in flat
    assert "therapist only" in flat
    # a range ending before it starts: 422
    r = c.get(f"/api/patients/{pid}/report.pdf?date_from=2026-12-10&date_to=2026-12-01", headers=h)
    assert r.status_code == 422


def test_erasing_a_patient_erases_their_notes_plans_and_doses(app: TestClient) -> None:
    from sqlalchemy import func, select

    from backend.app.db.models import SessionDose, SessionNote, TherapyPlan

    c = app
    h = add_user(c, "ther_e", "therapist")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)
    sid = _ended_reach_session(c, h, pid, t0_s=1000.0)
    plan = c.post(f"/api/patients/{pid}/plans", json=PLAN, headers=h).json()
    _tag(c, sid, plan["id"], 1, 0)
    assert c.put(f"/api/sessions/{sid}/note", json={"text": "n"}, headers=h).status_code == 200
    assert c.get(f"/api/sessions/{sid}/dose", headers=h).status_code == 200

    def count(model: Any) -> int:
        with _db(c).reader() as s:
            return int(s.scalar(select(func.count()).select_from(model)) or 0)

    assert [count(m) for m in (SessionNote, TherapyPlan, SessionDose, ExerciseRun)] == [1, 1, 1, 1]
    assert c.delete(f"/api/patients/{pid}", headers=h).status_code == 204
    assert [count(m) for m in (SessionNote, TherapyPlan, SessionDose, ExerciseRun)] == [0, 0, 0, 0]


def test_the_patient_export_carries_the_plans_and_the_notes_for_their_readers(
    app: TestClient,
) -> None:
    """A patient's export holds everything of theirs: prescriptions, sessions, events, plans
    and the therapist's notes; a researcher's export has the plans but no free text."""
    c = app
    h = add_user(c, "ther_x", "therapist")
    researcher = add_user(c, "res_x", "researcher")
    pid = new_patient(c, h)
    rx = new_prescription(c, h, pid)
    r = c.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    sid = r.json()["id"]
    text = "Tired today; fewer blocks."
    assert c.put(f"/api/sessions/{sid}/note", json={"text": text}, headers=h).status_code == 200
    plan = c.post(f"/api/patients/{pid}/plans", json=PLAN, headers=h).json()

    out = c.get(f"/api/patients/{pid}/export", headers=h).json()
    assert [p["id"] for p in out["plans"]] == [plan["id"]]
    assert [(n["session_id"], n["text"]) for n in out["notes"]] == [(sid, text)]
    assert out["notes"][0]["updated_by"] == "ther_x"

    theirs = c.get(f"/api/patients/{pid}/export", headers=researcher).json()
    assert [p["id"] for p in theirs["plans"]] == [plan["id"]]
    assert theirs["notes"] is None
    assert text not in str(theirs)
