"""Therapy plans, "next in plan", session notes, dose and the PDF report through the dashboard,
in headless Chromium, against a real service on the simulated arm: a plan is saved, its first
block is started with one click in a session (the virtual patient performs it), its progress
shows, and History shows the dose and takes a note that the downloaded report then contains.
Screenshots go to artifacts/dashboard/ (and SHOTS when set)."""

from __future__ import annotations

import datetime as dt
import io
import os
import re
from collections.abc import Iterator
from pathlib import Path

import pytest
from playwright.sync_api import Page, expect
from pypdf import PdfReader

from tests.frontend.conftest import ARTIFACTS, THERAPIST, LiveService, browser_page
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(900)  # the service starts slowly on a loaded machine

expect.set_options(timeout=60_000)

SHOTS = Path(os.environ.get("REHAB_TEST_SHOTS", str(ARTIFACTS)))
NOTE = "Reached all targets; tired at the end. Next time: 8 cm."


def _shot(page: Page, name: str) -> None:
    SHOTS.mkdir(parents=True, exist_ok=True)
    page.screenshot(path=str(SHOTS / f"{name}.png"), full_page=True)


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """A service of this module's own (its simulated arm is where this test left it)."""
    data = tmp_path_factory.mktemp("clinic-service-data")
    # a generous start: the simulated arm and the 3D view start slowly on a loaded machine
    with running_service(data, users=[(*THERAPIST, "therapist")], start_timeout_s=300) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-clinic") as pg:
        pg.set_default_timeout(60_000)  # a loaded test machine serves the first page slowly
        yield pg


def _press(page: Page, selector: str) -> None:
    """A click on the session page as its button's own click event: on a loaded machine the
    page's live drawing (plots, the 3D view) can keep Playwright's scroll-into-view waiting."""
    button = page.locator(selector)
    expect(button).to_be_enabled()
    button.dispatch_event("click")


def _start_therapy(page: Page) -> None:
    """Calibrate, acknowledge what stalls of a loaded machine latched, arm, start."""
    _press(page, "[data-action=calibrate]")
    expect(page.locator("#ss-state")).to_have_text("calibrated")
    _press(page, "[data-action=recover]")
    expect(page.locator("#ss-msg")).to_have_text("Acknowledge alarms: done.")
    for action, state in (("arm", "armed"), ("start", "running")):
        _press(page, f"[data-action={action}]")
        expect(page.locator("#ss-state")).to_have_text(state)


def _patient_with_prescription(page: Page, base_url: str) -> str:
    user, password = THERAPIST
    page.goto(base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.click("#pt-new")
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    code = page.locator("h1").inner_text().removeprefix("Patient ")
    page.fill("#ed-kx", "1500")
    page.fill("#ed-ky", "1500")
    page.select_option("#ed-method", "hybrid")
    expect(page.locator("#ed-activate")).to_be_enabled()
    page.click("#ed-activate")
    expect(page.locator("#ed-save-msg")).to_have_text("Saved and activated.")
    return code


def test_plan_next_block_dose_note_and_report(page: Page, live_service: LiveService) -> None:
    code = _patient_with_prescription(page, live_service.base_url)
    patient_url = page.url

    # a plan: 2 blocks of 4 reaches 6 cm away
    page.click("#pt-plans")
    expect(page.locator("h1")).to_have_text(f"Therapy plans of {code}")
    expect(page.locator("#pl-none")).to_be_visible()
    page.click("#pl-save")
    expect(page.locator("#pl-msg")).to_have_text("Give the plan a name.")
    page.fill("#pl-name", "Reaching, week 1")
    item = page.locator(".pl-item").first
    item.locator(".pl-n").fill("4")
    item.locator(".pl-dist").fill("60")  # out of range: said in the therapist's words
    page.click("#pl-save")
    expect(page.locator("#pl-msg")).to_have_text("Exercise 1: “Distance” must be from 1 to 30.")
    item.locator(".pl-dist").fill("6")
    item.locator(".pl-blocks").fill("2")
    page.click("#pl-save")
    expect(page.locator("#pl-msg")).to_have_text("Saved “Reaching, week 1” (version 1).")
    listed = page.locator("[data-plan] [data-plan-item='0']")
    expect(listed).to_have_text(
        "2 blocks of: Reach to 4 targets 6 cm away, each once, assist-as-needed, help 20–100 %"
    )
    _shot(page, "30-plans")

    # a session: the plan's next block with one click
    page.goto(patient_url)
    page.click("#rx-start")
    expect(page.locator("#ss-estop")).to_be_visible()
    step = page.locator("#pl-step")
    expect(step).to_be_visible()
    expect(page.locator("#pl-next")).to_be_disabled()
    expect(page.locator("#pl-step-why")).to_contain_text("Start therapy first")
    _start_therapy(page)  # calibrate, acknowledge what stalls latched, arm, start
    expect(page.locator("#ex-vp")).to_be_checked()  # the virtual patient performs the block
    nxt = page.locator("#pl-next")
    expect(nxt).to_have_text("Start next in plan: exercise 1, block 1 of 2")
    expect(nxt).to_be_enabled()
    _press(page, "#pl-next")
    expect(page.locator("#pl-step-msg")).to_have_text("Started block 1 of 2 of exercise 1.")
    expect(page.locator("#ex-what")).to_contain_text("assist-as-needed (virtual patient)")
    expect(page.locator("#ex-svg [data-target]")).to_have_count(4)
    expect(step.locator("[data-plan-item='0'] .badge")).to_have_text("running")
    _shot(page, "31-session-plan-running")
    trial = page.locator("#ex-trial")
    expect(trial).to_have_attribute("data-finished", "true", timeout=90_000)
    expect(trial).to_contain_text("finished: 8 of 8 trials")
    done = step.locator("[data-plan-item='0']")
    expect(done).to_have_attribute("data-done", "1", timeout=30_000)
    expect(done).to_contain_text("1 of 2 blocks done in this session")
    expect(done).to_contain_text("(1 in all sessions)")
    expect(nxt).to_have_text("Start next in plan: exercise 1, block 2 of 2")
    _shot(page, "32-session-plan-progress")
    _press(page, "[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended")
    expect(nxt).to_be_disabled()

    # History: the dose of the session, a note, the abort reason apart
    page.goto(patient_url)
    page.click("#pt-history")
    expect(page.locator("h1")).to_have_text(f"History of {code}")
    row = page.locator("#hs-rows tr").first
    expect(row.locator("[data-dose]")).to_contain_text(re.compile(r"^8 reps · moving \d+ s"))
    expect(page.locator("#dose-total")).to_contain_text("8 repetitions in 1 session")
    expect(page.locator("#dose-kinds")).to_contain_text("Reaching")
    expect(page.locator("#dose-method")).to_contain_text("at least 2 cm/s")
    expect(row.locator("[data-abort]")).to_have_text("")
    row.locator("[data-edit-note]").click()
    row.locator("[data-note-input]").fill(NOTE)
    row.locator("[data-note-save]").click()
    expect(row.locator(".note-text")).to_have_text(NOTE)
    page.reload()
    row = page.locator("#hs-rows tr").first
    expect(row.locator(".note-text")).to_have_text(NOTE)  # stored
    expect(row.locator("[data-edit-note]")).to_have_text("Edit note")
    page.locator("#dose-title").scroll_into_view_if_needed()
    _shot(page, "33-history-dose-notes")

    # the report over the last week, downloaded as the therapist clicks it
    today = dt.datetime.now(dt.UTC).date()
    start = today - dt.timedelta(days=7)
    page.fill("#rp-from", start.isoformat())
    page.fill("#rp-to", (start - dt.timedelta(days=1)).isoformat())
    page.locator("#rp-to").dispatch_event("change")
    expect(page.locator("#rp-msg")).to_have_text("The range ends before it starts.")
    page.fill("#rp-to", today.isoformat())
    page.locator("#rp-to").dispatch_event("change")
    expect(page.locator("#rp-msg")).to_have_text("")
    _shot(page, "34-history-report")
    with page.expect_download() as dl:
        page.click("#rp-download")
    assert (
        dl.value.suggested_filename == f"report-{code}-{start.isoformat()}-{today.isoformat()}.pdf"
    )
    content = Path(dl.value.path()).read_bytes()
    assert content.startswith(b"%PDF-")
    reader = PdfReader(io.BytesIO(content))
    text = " ".join(" ".join((p.extract_text() or "") for p in reader.pages).split())
    assert f"patient {code}" in text
    assert f"Sessions from {start.isoformat()} to {today.isoformat()}" in text
    assert "8 repetitions" in text
    assert NOTE in text
    assert "Movement time" in text
    (SHOTS / "35-report.pdf").write_bytes(content)
