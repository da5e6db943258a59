"""Exercises and progress through the dashboard, in headless Chromium, against a real service
on the simulated arm: two short reaching sessions in assist-as-needed mode performed by the
virtual patient, then their measures and the trend (with the assistance beside it) in the
patient's history, and the CSV and FHIR exports. Screenshots go to artifacts/dashboard/."""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Page, expect

from tests.frontend.conftest import (
    THERAPIST,
    LiveService,
    browser_page,
    shot,
)
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(300)

expect.set_options(timeout=30_000)

# 4 targets 6 cm away, out and back once: 8 trials of about 2-3 s each.
N_TARGETS = 4
DISTANCE_CM = 6
EXERCISE_TIMEOUT_MS = 90_000


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """A service of this module's own: the dashboard tests leave the shared one's simulated arm
    limp wherever their e-stop left it (a new session would first have to bring it back)."""
    data = tmp_path_factory.mktemp("exercise-service-data")
    with running_service(data, users=[(*THERAPIST, "therapist")]) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-exercise") as pg:
        yield pg


def _start_therapy(page: Page) -> None:
    """Calibrate, acknowledge what an earlier test's e-stop latched (the service is shared),
    arm, start."""
    page.click("[data-action=calibrate]")
    expect(page.locator("#ss-state")).to_have_text("calibrated")
    page.click("[data-action=recover]")
    expect(page.locator("#ss-msg")).to_have_text("Acknowledge alarms: done.")
    expect(page.locator(".alarm")).to_have_count(0)
    for action, state in (("arm", "armed"), ("start", "running")):
        page.click(f"[data-action={action}]")
        expect(page.locator("#ss-state")).to_have_text(state)


def _reaching_session(page: Page, n: int) -> None:
    """From the patient page: a session with one short assist-as-needed reaching exercise."""
    page.click("#rx-start")
    expect(page.locator("#ss-estop")).to_be_visible()
    expect(page.locator("#ex-start")).to_be_disabled()  # not running yet
    _start_therapy(page)
    expect(page.locator("#ss-lease")).to_contain_text("holds control")
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", "stiffness_hybrid")

    page.select_option("#ex-kind", "reach")
    page.select_option("#ex-mode", "assist_as_needed")
    page.fill("#ex-n", str(N_TARGETS))
    page.fill("#ex-dist", str(DISTANCE_CM))
    page.fill("#ex-reps", "1")
    expect(page.locator("#ex-vp")).to_be_checked()
    page.fill("#ex-weak", "50")
    if n == 1:
        shot(page, "20-exercise-form")
        # a value the service refuses comes back in its own words
        page.fill("#ex-dist", "40")
        page.click("#ex-start")
        expect(page.locator("#ex-msg")).to_have_class("error-text")
        expect(page.locator("#ex-msg")).to_contain_text(
            "distance (m): must be less than or equal to 0.3"
        )
        page.fill("#ex-dist", str(DISTANCE_CM))
    expect(page.locator("#ex-start")).to_be_enabled()
    page.click("#ex-start")
    expect(page.locator("#ex-msg")).to_contain_text("Started")
    expect(page.locator("#ex-stop")).to_be_enabled()
    expect(page.locator("#ex-start")).to_be_disabled()

    # targets, path and the moving reference are drawn; progress advances
    expect(page.locator("#ex-svg [data-target]")).to_have_count(N_TARGETS)
    expect(page.locator("#ex-svg [data-path]")).not_to_have_count(0)
    expect(page.locator("#ex-svg #ex-ref")).to_be_visible()
    expect(page.locator("#ex-svg #ex-hand")).to_be_visible()
    expect(page.locator("#ex-what")).to_contain_text("assist-as-needed (virtual patient)")
    expect(page.locator("#ex-trial")).to_contain_text(re.compile(r"trial \d of 8"))
    expect(page.locator("#ex-k")).to_contain_text("% of the prescription")
    trial = page.locator("#ex-trial")
    expect(trial).to_have_attribute("data-trials-ended", re.compile(r"^[1-8]$"), timeout=30_000)
    expect(page.locator("#ex-svg [data-current='true']")).to_have_count(1, timeout=10_000)
    if n == 1:
        # Headless Chromium draws WebGL in software: the page shows the arm in 2D instead of
        # the 3D view (tests/frontend/test_viewer_embedding.py; the 3D view's drawing of the
        # exercise: tests/backend/viewer/test_browser.py::test_view_shows_the_exercise)
        expect(page.locator("#ss-viewer-panel")).to_have_attribute("data-view", "2d")
        page.locator("#ss-arm2d").scroll_into_view_if_needed()
        expect(page.locator("#ss-arm2d")).to_have_attribute("data-drawn", "arm")
        shot(page, "21-exercise-running")

    expect(trial).to_have_attribute("data-finished", "true", timeout=EXERCISE_TIMEOUT_MS)
    expect(trial).to_contain_text("finished: 8 of 8 trials")
    expect(page.locator("#ex-ok")).to_contain_text(re.compile(r"\d of 8 ended trials"))
    # the adaptations are in the session's event list
    expect(page.locator("#ss-events")).to_contain_text(re.compile(r"assist|exercise", re.I))
    if n == 1:
        shot(page, "22-exercise-finished")

    page.click("[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended")
    expect(page.locator("#ex-start")).to_be_disabled()


def test_reaching_sessions_and_progress(page: Page, live_service: LiveService) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")

    page.click("#pt-new")
    page.select_option("#new-side", "right")
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    code = page.locator("h1").inner_text().removeprefix("Patient ")
    page.fill("#ed-kx", "1500")
    page.fill("#ed-ky", "1500")
    page.select_option("#ed-method", "hybrid")
    expect(page.locator("#ed-kt1")).to_have_text("113.4 N·m/rad")  # the hybrid result is in
    expect(page.locator("#ed-activate")).to_be_enabled()
    page.click("#ed-activate")
    expect(page.locator("#ed-save-msg")).to_have_text("Saved and activated.")
    patient_url = page.url

    for n in (1, 2):  # a trend needs two sessions
        _reaching_session(page, n)
        page.goto(patient_url)
        expect(page.locator("#rx-start")).to_be_enabled()

    page.click("#pt-history")
    expect(page.locator("h1")).to_have_text(f"History of {code}")
    rows = page.locator("#hs-rows tr")
    expect(rows).to_have_count(2)
    for i in range(2):
        rows.nth(i).locator("[data-measures]").click()
        table = page.locator("#hs-m-rows")
        mt = table.locator("tr[data-measure='movement_time_s']")
        expect(mt).to_contain_text("Movement time")
        expect(mt.locator("td").nth(2)).to_have_text("s")
        value = float(mt.locator("td.num").inner_text())
        assert 0.2 < value < 10.0, value
        expect(table.locator("tr[data-measure='peak_speed_m_per_s'] td").nth(2)).to_have_text(
            "cm/s"
        )
        expect(page.locator("#hs-m-help")).to_contain_text("mean stiffness scale")
        share = table.locator("tr[data-measure='assisted_share'] td")
        expect(share.nth(2)).to_have_text("%")
    shot(page, "23-history-measures")

    expect(page.locator("#pg-n")).to_contain_text("2 measured sessions")
    trend = page.locator("[data-trend='movement_time_s']")
    expect(trend).to_be_visible()
    expect(trend.locator("[data-slope]")).to_contain_text(re.compile(r"[+−]\d+\.\d+ s per session"))
    expect(trend.locator("[data-slope]")).to_contain_text("over 2 sessions")
    expect(trend.locator("canvas.help")).to_be_visible()
    expect(trend.locator("[data-help]")).to_contain_text("stiffness scale")
    expect(trend.locator("[data-help]")).to_contain_text("time assisted")
    trend.scroll_into_view_if_needed()
    shot(page, "24-progress")

    with page.expect_download() as dl:
        page.click("#pg-csv")
    text = Path(dl.value.path()).read_text(encoding="utf-8")
    table_rows = list(csv.DictReader(io.StringIO(text)))
    assert len(table_rows) == 2, text
    assert all(r["movement_time_s"] for r in table_rows), text

    with page.expect_download() as dl:
        rows.first.locator("a[data-fhir]").click()
    bundle = json.loads(Path(dl.value.path()).read_text(encoding="utf-8"))
    assert bundle["resourceType"] == "Bundle"
    assert any(e["resource"]["resourceType"] == "Observation" for e in bundle.get("entry", [])), (
        bundle
    )


def test_trace_and_free_exploration_can_be_stopped(page: Page, live_service: LiveService) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.click("#pt-new")
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    page.select_option("#ed-method", "hybrid")
    expect(page.locator("#ed-activate")).to_be_enabled()
    page.click("#ed-activate")
    expect(page.locator("#ed-save-msg")).to_have_text("Saved and activated.")
    page.click("#rx-start")
    _start_therapy(page)

    # a passive circle: its path is drawn, the keyboard reaches Start, Stop ends it
    page.select_option("#ex-kind", "trace")
    expect(page.locator("#ex-reach")).to_be_hidden()
    page.select_option("#ex-mode", "passive")
    page.select_option("#ex-path", "circle")
    page.fill("#ex-size", "3")
    page.fill("#ex-speed", "4")
    # 50 laps (about two minutes): still running when this test, slowed by a busy machine, stops
    # it (one lap, 2.4 s, had ended before the click once)
    page.fill("#ex-laps", "50")
    page.locator("#ex-size").press("Enter")  # Enter in a field starts nothing
    page.wait_for_timeout(300)
    expect(page.locator("#ex-msg")).to_have_text("")
    page.locator("#ex-start").focus()
    page.keyboard.press("Enter")
    expect(page.locator("#ex-msg")).to_contain_text("Started")
    expect(page.locator("#ex-what")).to_contain_text("Trace a path, passive")
    expect(page.locator("#ex-svg [data-path]")).to_have_count(1)
    expect(page.locator("#ex-svg #ex-ref")).to_be_visible()
    shot(page, "25-exercise-trace")
    page.click("#ex-stop")
    expect(page.locator("#ex-msg")).to_contain_text("Stopped")
    # free exploration next: no targets, no path. After a stop the arm glides back to the
    # prescription's reference point, and the next exercise may start at once.
    page.select_option("#ex-kind", "free_exploration")
    page.fill("#ex-dur", "30")
    expect(page.locator("#ex-start")).to_be_enabled()
    page.click("#ex-start")
    expect(page.locator("#ex-msg")).to_contain_text("Started")
    expect(page.locator("#ex-trial")).to_contain_text(re.compile(r"\d+ of 30 s"))
    expect(page.locator("#ex-svg [data-target]")).to_have_count(0)
    page.click("#ex-stop")
    expect(page.locator("#ex-msg")).to_contain_text("Stopped")
    page.click("[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended")
