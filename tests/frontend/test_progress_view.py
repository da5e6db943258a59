"""The progress view as a clinician reads it, in headless Chromium against the real service: a
patient's history with six reaching sessions a week apart (movement time falling), a passive
tracing session and an aborted one, recorded through the service's own storage (the synthetic
recordings with known answers of the outcome API tests) before the service starts. Dates on
the axis, the method of the trend label, filters by kind and mode, and the aborted session left
out unless asked for. Screenshots go to artifacts/dashboard/ and /tmp/clinic-shots/."""

from __future__ import annotations

import datetime as dt
import re
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from playwright.sync_api import Page, expect

from backend.app.db.models import SessionState, TherapySession
from backend.app.main import create_app
from backend.exercises import ExerciseKind, ExerciseMode, ExerciseSpec, PathShape
from tests.backend.app.conftest import PASSWORD, add_user, make_settings, new_patient
from tests.backend.app.conftest import new_prescription as add_prescription
from tests.backend.app.test_outcomes_api import (
    REACH_SPEC,
    _db,
    _end,
    _reach_recording,
    _record,
    _session,
    _trace_recording,
)
from tests.frontend.conftest import ARTIFACTS, browser_page
from tests.live_service import ADMIN_PASSWORD, running_service

pytestmark = pytest.mark.timeout(600)
expect.set_options(timeout=60_000)

SHOTS = Path("/tmp/clinic-shots")
THERAPIST = "ther_progress"
FIRST_DAY = dt.datetime(2026, 11, 2, 9, 30, tzinfo=dt.UTC)


def _shot(page: Page, name: str) -> None:
    for folder in (ARTIFACTS, SHOTS):
        folder.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(folder / f"{name}.png"), full_page=True)


def _seed(data: Path) -> str:
    """The patient's sessions, written with the app on the data folder the service will use;
    the patient's id."""
    settings = make_settings(data, admin_password=ADMIN_PASSWORD)
    trace_spec = ExerciseSpec(
        kind=ExerciseKind.TRACE,
        mode=ExerciseMode.PASSIVE,
        centre_m=(0.12, 0.34),
        path=PathShape.CIRCLE,
        size_m=0.04,
    )
    with TestClient(create_app(settings)) as c:
        h = add_user(c, THERAPIST, "therapist")
        pid = new_patient(c, h)
        add_prescription(c, h, pid)
        plan = [
            (REACH_SPEC, _reach_recording(1.3 - 0.1 * k, 0.8, 100.0 * (k + 1))) for k in range(6)
        ]
        plan.insert(3, (trace_spec, _trace_recording(trace_spec, 0.005, 5000.0)))
        plan.append((REACH_SPEC, _reach_recording(1.0, 0.8, 9000.0)))  # to be aborted
        sids = []
        for spec, rows in plan:
            sid = _session(c, h, pid)
            _record(c, h, sid, spec, rows)
            _end(c, h, sid)
            sids.append(sid)
        with _db(c).writer() as s:
            for k, sid in enumerate(sids):
                row = s.get(TherapySession, uuid.UUID(sid))
                assert row is not None
                row.started_at = FIRST_DAY + dt.timedelta(days=7 * k)
            last = s.get(TherapySession, uuid.UUID(sids[-1]))
            assert last is not None
            last.state = SessionState.ABORTED
    return pid


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    data = tmp_path_factory.mktemp("progress-service")
    pid = _seed(data)
    with running_service(data, start_timeout_s=300) as url:
        yield url, pid


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-progress") as pg:
        pg.set_default_timeout(60_000)
        yield pg


def test_progress_with_dates_filters_and_a_stated_trend_method(
    page: Page, service: tuple[str, str]
) -> None:
    base, pid = service
    page.goto(f"{base}/#/login")
    page.fill("#login-user", THERAPIST)
    page.fill("#login-pass", PASSWORD)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.goto(f"{base}/#/patients/{pid}/history")

    # Seven counted sessions (six reaching, one passive tracing); the aborted one left out.
    n = page.locator("#pg-n")
    expect(n).to_contain_text("7 measured sessions, Nov 2, 2026 to Dec 14, 2026")
    expect(page.locator("#pg-excluded")).to_have_text("1 session left out (1 aborted).")
    expect(page.locator("#pg-method")).to_contain_text("at least 5 sessions")
    expect(page.locator("#pg-method")).to_contain_text("95 % confidence interval")
    expect(page.locator("#pg-sessions tbody tr")).to_have_count(7)
    expect(page.locator("#pg-sessions tbody tr").nth(3)).to_contain_text("tracing (passive)")

    # Reaching only: movement time falls week by week, a named trend with its interval.
    page.select_option("#pg-kind", "reach")
    expect(n).to_contain_text("6 measured sessions")
    mt = page.locator("[data-trend='movement_time_s']")
    expect(mt.locator("[data-label]")).to_have_text("improving")
    expect(mt.locator("[data-slope]")).to_contain_text(re.compile(r"−0\.\d+ s per session"))
    expect(mt.locator("[data-slope]")).to_contain_text("95 % interval")
    expect(mt.locator("canvas").first).to_have_attribute(
        "data-dates", re.compile(r"^Nov 2, 2026 \| Nov 9, 2026 \| .*Dec 14, 2026$")
    )
    mt.scroll_into_view_if_needed()
    _shot(page, "progress-1-reaching")

    # Passive tracing: one session, no trend named.
    page.select_option("#pg-kind", "")
    page.select_option("#pg-mode", "passive")
    expect(n).to_contain_text("1 measured session,")
    expect(page.locator("[data-trend] [data-label]").first).to_have_text("too few sessions")
    _shot(page, "progress-2-passive")

    # The aborted session comes in when asked for.
    page.select_option("#pg-mode", "")
    page.check("#pg-short")
    expect(n).to_contain_text("8 measured sessions")
    expect(page.locator("#pg-excluded")).to_have_count(0)
    expect(page.locator("#pg-csv")).to_have_attribute("href", re.compile(r"include_short=true"))
