"""Outcome measures, progress and exports from recordings with known answers, on SQLite and
PostgreSQL (robot disabled: the recordings are written as the session manager writes them,
through the real chunk codec, and the sessions end through the real route).

A reach trial: the target appears (trial_index changes, ``p_cue_m`` shows it), the hand rests
for the reaction time, then moves to it in a minimum-jerk movement of duration D. With the
segmentation's thresholds (onset 2 cm/s, offset 1 cm/s) the measured onset and offset are where
the minimum-jerk speed crosses them, computed here in closed form.
"""

from __future__ import annotations

import csv
import io
import json
import math
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from numpy.typing import NDArray
from pydantic import SecretStr
from sqlalchemy import func, select

from backend.app.db import Database
from backend.app.db.models import ExerciseRun, SessionOutcome
from backend.app.exercise_runs import spec_to_json
from backend.app.main import create_app
from backend.app.recording import CODEC_ID, RECORDING_DTYPE, encode_chunk
from backend.exercises import ExerciseKind, ExerciseMode, ExerciseSpec, PathShape, circle_path
from backend.outcomes import SEGMENTATION_V1, UCUM_SYSTEM, Measure, values_from_bundle
from tests.backend.app.conftest import (
    add_user,
    login,
    make_settings,
    new_patient,
    new_prescription,
)

FS_HZ = 200.0
L_M = 0.06
RT_S = 0.3
CENTRE_M = np.array([0.12, 0.34])
TARGETS_M = [CENTRE_M + np.array([L_M, 0.0]), CENTRE_M, CENTRE_M + np.array([0.0, L_M]), CENTRE_M]


@pytest.fixture
def app(tmp_path: Path, database_url: str) -> Iterator[TestClient]:
    settings = make_settings(tmp_path, database_url=SecretStr(database_url))
    with TestClient(create_app(settings)) as c:
        yield c


def _db(c: TestClient) -> Database:
    db: Database = c.app.state.ctx.db  # type: ignore[attr-defined]
    return db


def _mj_speed_crossings_s(duration_s: float, speed_m_per_s: float) -> tuple[float, float]:
    """Times after the start where the minimum-jerk speed of L_M over duration_s rises above
    and falls below ``speed_m_per_s``."""
    tau = np.linspace(0.0, 1.0, 200_001)
    v = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) * L_M / duration_s
    above = np.flatnonzero(v >= speed_m_per_s)
    return float(tau[above[0]]) * duration_s, float(tau[above[-1] + 1]) * duration_s


def _rows(n: int) -> NDArray[np.void]:
    rows = np.zeros(n, dtype=RECORDING_DTYPE)
    rows["p_ref_m"] = np.nan
    rows["p_cue_m"] = np.nan
    rows["k_scale"] = 1.0
    rows["trial_index"] = -1
    return rows


def _reach_recording(duration_s: float, k_scale: float, t0_s: float) -> NDArray[np.void]:
    """1 s without exercise, 0.5 s lead-in, then 4 trials (out, back, out, back) of RT_S rest,
    a minimum-jerk movement of duration_s and 0.7 s at the target."""
    trial_s = RT_S + duration_s + 0.7
    n_pre, n_lead, n_trial = int(FS_HZ), int(0.5 * FS_HZ), int(trial_s * FS_HZ)
    rows = _rows(n_pre + n_lead + 4 * n_trial)
    rows["t_monotonic_s"] = t0_s + np.arange(len(rows)) / FS_HZ
    rows["cycle"] = np.arange(len(rows))
    rows["p_m"] = CENTRE_M
    ex = slice(n_pre, None)
    rows["p_ref_m"][ex] = CENTRE_M
    rows["k_scale"][ex] = k_scale
    start = CENTRE_M
    for k, target in enumerate(TARGETS_M):
        i0 = n_pre + n_lead + k * n_trial
        seg = slice(i0, i0 + n_trial)
        rows["trial_index"][seg] = k
        rows["p_cue_m"][seg] = target
        tau = np.clip((np.arange(n_trial) / FS_HZ - RT_S) / duration_s, 0.0, 1.0)
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        rows["p_m"][seg] = start + s[:, None] * (target - start)
        rows["assisted"][seg] = (tau > 0.5) & (tau < 1.0)  # the second half of each movement
        start = target
    rows["force_n"] = [1.0, 0.0]
    return rows


def _trace_recording(spec: ExerciseSpec, offset_m: float, t0_s: float) -> NDArray[np.void]:
    """The hand goes round the spec's circle ``offset_m`` outside it at 5 cm/s (one lap)."""
    r_m = spec.size_m + offset_m
    lap_s = 2 * math.pi * r_m / 0.05
    n = int(lap_s * FS_HZ)
    rows = _rows(n + int(FS_HZ))
    rows["t_monotonic_s"] = t0_s + np.arange(len(rows)) / FS_HZ
    rows["cycle"] = np.arange(len(rows))
    centre = np.asarray(spec.centre_m)
    rows["p_m"] = centre + np.array([r_m, 0.0])
    a = 2 * math.pi * np.arange(n) / n
    rows["p_m"][:n] = centre + r_m * np.stack([np.cos(a), np.sin(a)], axis=1)
    rows["p_ref_m"] = rows["p_m"]
    rows["trial_index"][:n] = 0
    rows["p_cue_m"][:n] = rows["p_m"][:n]
    return rows


def _session(c: TestClient, h: dict[str, str], pid: str) -> str:
    rx = c.get(f"/api/patients/{pid}/prescriptions", headers=h).json()[-1]
    r = c.post(f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def _record(
    c: TestClient,
    h: dict[str, str],
    sid: str,
    spec: ExerciseSpec,
    rows: NDArray[np.void],
    *,
    chunk: int = 250,
) -> None:
    """Store an exercise run and its recording as the session manager does."""
    user = c.get("/api/auth/me", headers=h).json()["id"]
    t_start = float(rows["t_monotonic_s"][np.flatnonzero(np.isfinite(rows["p_ref_m"][:, 0]))[0]])
    with _db(c).writer() as s:
        s.add(
            ExerciseRun(
                session_id=uuid.UUID(sid),
                spec=spec_to_json(spec),
                geometry={"targets_m": [], "paths_m": [], "n_trials": 4, "duration_s": 10.0},
                virtual_patient=None,
                started_by=uuid.UUID(user),
                t_started_monotonic_s=t_start - 0.001,
                trials_ended=4,
                trials_succeeded=4,
            )
        )
        from backend.app.db.models import RecordingChunk

        for seq, i in enumerate(range(0, len(rows), chunk)):
            part = rows[i : i + chunk]
            s.add(
                RecordingChunk(
                    session_id=uuid.UUID(sid),
                    seq=seq,
                    n_samples=len(part),
                    first_cycle=int(part["cycle"][0]),
                    t0_monotonic_s=float(part["t_monotonic_s"][0]),
                    codec=CODEC_ID,
                    data=encode_chunk(part),
                )
            )


def _end(c: TestClient, h: dict[str, str], sid: str) -> None:
    r = c.post(f"/api/sessions/{sid}/end", headers=h)
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "ended", r.text
    c.app.state.ctx.sessions.flush_outcomes()  # type: ignore[attr-defined]


REACH_SPEC = ExerciseSpec(
    kind=ExerciseKind.REACH,
    mode=ExerciseMode.ASSIST_AS_NEEDED,
    centre_m=(float(CENTRE_M[0]), float(CENTRE_M[1])),
    n_targets=2,
    distance_m=L_M,
)


def test_reach_measures_have_the_known_answers_and_are_stored_at_the_end(
    app: TestClient,
) -> None:
    c = app
    h = add_user(c, "ther_m", "therapist")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)
    sid = _session(c, h, pid)
    r = c.get(f"/api/sessions/{sid}/measures", headers=h)
    assert r.status_code == 409
    assert "no recording yet" in r.json()["detail"]
    duration_s = 1.0
    _record(c, h, sid, REACH_SPEC, _reach_recording(duration_s, 0.8, t0_s=1000.0))
    live = c.get(f"/api/sessions/{sid}/measures", headers=h).json()  # not ended: computed now
    assert live["cached"] is False
    with _db(c).reader() as s:
        assert s.scalar(select(func.count()).select_from(SessionOutcome)) == 0
    _end(c, h, sid)
    with _db(c).reader() as s:
        stored = s.get(SessionOutcome, uuid.UUID(sid))
    assert stored is not None  # computed when the session ended
    m = c.get(f"/api/sessions/{sid}/measures", headers=h).json()
    assert m["cached"] is True
    assert m["computed_at"].startswith(stored.computed_at.isoformat()[:19])
    assert m["values"] == live["values"]

    on_s, off_s = _mj_speed_crossings_s(duration_s, SEGMENTATION_V1.onset_speed_m_per_s)
    _, off_s = _mj_speed_crossings_s(duration_s, SEGMENTATION_V1.offset_speed_m_per_s)
    dt = 1.0 / FS_HZ
    assert [mv["trial_index"] for mv in m["movements"]] == [0, 1, 2, 3]
    for mv in m["movements"]:
        assert mv["movement_time_s"] == pytest.approx(off_s - on_s, abs=2 * dt)
        assert mv["reaction_time_s"] == pytest.approx(RT_S + on_s, abs=2 * dt)
        assert mv["endpoint_error_m"] == pytest.approx(0.0, abs=0.002)
        assert mv["path_length_ratio"] == pytest.approx(1.0, abs=1e-3)
        assert mv["initial_direction_error_rad"] == pytest.approx(0.0, abs=1e-3)
        assert mv["mean_path_deviation_m"] == pytest.approx(0.0, abs=1e-4)
        assert mv["mean_force_n"] == pytest.approx(1.0, rel=1e-6)
        assert mv["n_speed_peaks"] == 1
    values = {v["measure"]: v for v in m["values"]}
    assert values["n_movements"]["value"] == 4
    assert values["workspace_area_cm2"]["unit"] == "cm2"
    # the hull of the centre and the two targets: half of 6 cm × 6 cm
    assert values["workspace_area_cm2"]["value"] == pytest.approx(18.0, rel=1e-3)
    assert values["movement_time_s"]["label"] == "Movement time"
    assert m["mean_k_scale"] == pytest.approx(0.8, rel=1e-6)
    # half of each movement: 4 × 0.5 s of the 8.5 s of exercise
    assert m["assisted_share"] == pytest.approx(4 * 0.5 / 8.5, abs=2.0 / FS_HZ)


def test_a_traced_lap_is_measured_against_the_drawn_path(app: TestClient) -> None:
    c = app
    h = add_user(c, "ther_t", "therapist")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)
    sid = _session(c, h, pid)
    spec = ExerciseSpec(
        kind=ExerciseKind.TRACE,
        mode=ExerciseMode.ACTIVE,
        centre_m=(0.12, 0.34),
        path=PathShape.CIRCLE,
        size_m=0.04,
    )
    _record(c, h, sid, spec, _trace_recording(spec, 0.005, t0_s=50.0))
    _end(c, h, sid)
    m = c.get(f"/api/sessions/{sid}/measures", headers=h).json()
    assert len(m["movements"]) == 1
    mv = m["movements"][0]
    # 5 mm outside the circle (drawn as a polyline: a little more to its chords)
    assert mv["mean_path_deviation_m"] == pytest.approx(0.005, abs=3e-4)
    start = circle_path(spec.centre_m, spec.size_m).end_m
    assert mv["endpoint_error_m"] == pytest.approx(math.dist(start, (0.165, 0.34)), abs=1e-3)


def test_progress_trends_csv_and_fhir_over_five_sessions(app: TestClient) -> None:
    c = app
    h = add_user(c, "ther_p", "therapist")
    researcher = add_user(c, "res_p", "researcher")
    pid = new_patient(c, h, notes="a private note")
    new_prescription(c, h, pid)
    empty = _session(c, h, pid)
    _end(c, h, empty)  # ended without an exercise: not a measured session
    sids = []
    plan = ((1.2, 0.8), (1.1, 0.7), (1.0, 0.6), (0.9, 0.5), (0.8, 0.4))
    for k, (duration_s, k_scale) in enumerate(plan):
        sid = _session(c, h, pid)
        _record(c, h, sid, REACH_SPEC, _reach_recording(duration_s, k_scale, 100.0 * (k + 1)))
        _end(c, h, sid)
        sids.append(sid)
    r = c.get(f"/api/patients/{pid}/progress", headers=researcher)
    assert r.status_code == 200, r.text
    pg = r.json()
    assert [s["session_id"] for s in pg["sessions"]] == sids
    assert [s["mean_k_scale"] for s in pg["sessions"]] == pytest.approx([0.8, 0.7, 0.6, 0.5, 0.4])
    assert pg["sessions"][0]["exercise_kinds"] == ["reach"]
    assert pg["sessions"][0]["exercise_modes"] == ["assist_as_needed"]
    assert "95 % confidence interval" in pg["trend_method"]
    assert pg["min_sessions_for_trend"] == 5
    trends = {t["measure"]: t for t in pg["trends"]}
    mt = trends["movement_time_s"]
    expected = []
    for duration_s, _ in plan:
        on_s, _ = _mj_speed_crossings_s(duration_s, SEGMENTATION_V1.onset_speed_m_per_s)
        _, off_s = _mj_speed_crossings_s(duration_s, SEGMENTATION_V1.offset_speed_m_per_s)
        expected.append(off_s - on_s)
    slope = float(np.polyfit(range(5), expected, 1)[0])
    assert mt["slope_per_session"] == pytest.approx(slope, abs=2.0 / FS_HZ)
    assert mt["n"] == 5
    assert mt["improving"] is True
    assert mt["trend_label"] == "improving"
    low, high = mt["slope_ci95_per_session"]
    assert low < mt["slope_per_session"] < high < 0
    assert mt["unit"] == "s"
    assert mt["mean_k_scale_slope_per_session"] == pytest.approx(-0.1, abs=1e-6)
    assert mt["gain_with_more_help"] is False  # the help went down
    peak = trends["peak_speed_m_per_s"]
    assert peak["slope_per_session"] > 0
    assert peak["improving"] is True
    assert all("gain_with_more_help" in t for t in pg["trends"])

    r = c.get(f"/api/patients/{pid}/progress.csv", headers=h)
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    code = c.get(f"/api/patients/{pid}", headers=h).json()["code"]
    assert [row["session_id"] for row in rows] == sids
    assert {row["patient_id"] for row in rows} == {code}
    assert "private" not in r.text
    assert float(rows[0]["workspace_area_cm2"]) == pytest.approx(18.0, rel=1e-3)
    assert [float(row["mean_k_scale"]) for row in rows] == pytest.approx([0.8, 0.7, 0.6, 0.5, 0.4])
    assert rows[0]["exercise"].startswith("reach, 2 targets")

    r = c.get(f"/api/sessions/{sids[0]}/fhir", headers=researcher)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("application/fhir+json")
    bundle = json.loads(r.text)
    assert bundle["resourceType"] == "Bundle"
    assert bundle["type"] == "collection"
    for entry in bundle["entry"]:
        o = entry["resource"]
        assert o["resourceType"] == "Observation"
        assert o["status"] == "final"
        assert o["subject"] == {"reference": f"Patient/{code}"}
        q = o["valueQuantity"]
        assert q["system"] == UCUM_SYSTEM
        assert q["unit"] == q["code"]
    back = values_from_bundle(bundle)
    m = c.get(f"/api/sessions/{sids[0]}/measures", headers=h).json()
    shown = {v["measure"]: v["value"] for v in m["values"]}
    assert back[Measure.MOVEMENT_TIME] == pytest.approx(shown["movement_time_s"])
    assert back[Measure.WORKSPACE_AREA] * 1e4 == pytest.approx(shown["workspace_area_cm2"])
    assert "private" not in r.text
    assert c.get(f"/api/sessions/{empty}/fhir", headers=h).status_code == 409

    # erasure cascades to the exercise runs and the stored measures
    assert c.delete(f"/api/patients/{pid}", headers=h).status_code == 204
    with _db(c).reader() as s:
        assert s.scalar(select(func.count()).select_from(ExerciseRun)) == 0
        assert s.scalar(select(func.count()).select_from(SessionOutcome)) == 0


def test_stored_exercise_runs_round_trip(app: TestClient) -> None:
    c = app
    h = add_user(c, "ther_r", "therapist")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)
    sid = _session(c, h, pid)
    _record(c, h, sid, REACH_SPEC, _reach_recording(1.0, 0.8, t0_s=10.0))
    runs = c.get(f"/api/sessions/{sid}/exercises", headers=h).json()
    assert len(runs) == 1
    run: dict[str, Any] = runs[0]
    assert run["spec"]["kind"] == "reach"
    assert run["spec"]["centre_m"] == list(REACH_SPEC.centre_m)
    assert run["spec"]["k_scale_initial"] is None
    assert run["status"] is None
    from backend.app.exercise_runs import spec_from_json

    assert spec_from_json(run["spec"]) == REACH_SPEC
    assert run["started_by"] == "ther_r"
    assert run["trials_ended"] == 4


def test_an_exercise_left_open_by_a_crash_is_closed_at_the_next_start(
    tmp_path: Path, database_url: str
) -> None:
    settings = make_settings(tmp_path, database_url=SecretStr(database_url))
    with TestClient(create_app(settings)) as c:
        h = add_user(c, "ther_c", "therapist")
        pid = new_patient(c, h)
        new_prescription(c, h, pid)
        sid = _session(c, h, pid)
        _record(c, h, sid, REACH_SPEC, _reach_recording(1.0, 0.8, t0_s=10.0))
        assert c.get(f"/api/sessions/{sid}/exercises", headers=h).json()[0]["ended_at"] is None
    with TestClient(create_app(settings)) as c:  # the next start of the service
        h = login(c, "ther_c")
        run = c.get(f"/api/sessions/{sid}/exercises", headers=h).json()[0]
        assert run["ended_at"] is not None
        assert run["end_reason"].startswith("interrupted")
        events = c.get(f"/api/sessions/{sid}/events", headers=h).json()
        # (the start also ends the session nobody calibrated: its own event comes after)
        assert any(e["message"].startswith("exercise ended: interrupted") for e in events), events


def test_progress_filters_and_leaves_out_aborted_and_short_sessions(app: TestClient) -> None:
    from backend.app.db.models import SessionState, TherapySession

    c = app
    h = add_user(c, "ther_f", "therapist")
    pid = new_patient(c, h)
    new_prescription(c, h, pid)
    trace_spec = ExerciseSpec(
        kind=ExerciseKind.TRACE,
        mode=ExerciseMode.PASSIVE,
        centre_m=(0.12, 0.34),
        path=PathShape.CIRCLE,
        size_m=0.04,
    )
    kinds = {}
    for name, spec, rows in (
        ("reach", REACH_SPEC, _reach_recording(1.0, 0.8, t0_s=100.0)),
        ("trace", trace_spec, _trace_recording(trace_spec, 0.005, t0_s=200.0)),
        ("aborted", REACH_SPEC, _reach_recording(1.0, 0.8, t0_s=300.0)),
    ):
        sid = _session(c, h, pid)
        _record(c, h, sid, spec, rows)
        _end(c, h, sid)
        kinds[name] = sid
    with _db(c).writer() as s:
        row = s.get(TherapySession, uuid.UUID(kinds["aborted"]))
        assert row is not None
        row.state = SessionState.ABORTED

    def ids(**params: Any) -> list[str]:
        r = c.get(f"/api/patients/{pid}/progress", params=params, headers=h)
        assert r.status_code == 200, r.text
        return [x["session_id"] for x in r.json()["sessions"]]

    assert ids() == [kinds["reach"], kinds["trace"]]  # a traced lap is one movement: kept
    pg = c.get(f"/api/patients/{pid}/progress", headers=h).json()
    assert [(x["session_id"], x["reason"]) for x in pg["excluded"]] == [
        (kinds["aborted"], "aborted")
    ]
    assert ids(include_short="true") == [kinds["reach"], kinds["trace"], kinds["aborted"]]
    assert ids(kind="trace") == [kinds["trace"]]
    assert ids(mode="passive") == [kinds["trace"]]
    assert ids(kind="reach", mode="passive") == []
    assert c.get(f"/api/patients/{pid}/progress?kind=juggling", headers=h).status_code == 422
    r = c.get(f"/api/patients/{pid}/progress.csv", params={"kind": "reach"}, headers=h)
    assert [row["session_id"] for row in csv.DictReader(io.StringIO(r.text))] == [kinds["reach"]]
