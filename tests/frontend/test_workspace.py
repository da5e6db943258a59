"""The patient's workspace by hand, in headless Chromium against a real service on the
simulated arm (issue 16, item 2): the prescription's pose is entered as the hand's position on
the table in cm (solved into joint angles, which stay under "Advanced"; click to place), the
workspace is recorded in a session while the simulated patient's hand moves, and then the
editor draws it and refuses a hand position outside it with the distance in cm.
Screenshots go to artifacts/dashboard/."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from playwright.sync_api import Page, expect

from tests.frontend.conftest import THERAPIST, LiveService, browser_page, shot
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(600)
expect.set_options(timeout=60_000)  # a deadline for a loaded machine, not a speed


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    data = tmp_path_factory.mktemp("workspace-service-data")
    with running_service(data, users=[(*THERAPIST, "therapist")]) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-workspace") as pg:
        yield pg


def test_the_hand_position_on_the_table_and_the_recorded_workspace(
    page: Page, live_service: LiveService
) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    # at 1280 px the top bar is one line: brand, menu and the account side by side
    tops = page.evaluate(
        """() => [".brand", "#nav", "#who"].map((s) => {
          const r = document.querySelector(s).getBoundingClientRect();
          return [Math.round(r.top + r.height / 2), Math.round(r.width)]; })"""
    )
    tops = [t for t, _w in tops]
    assert max(tops) - min(tops) <= 4, tops
    page.click("#pt-new")
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")

    # the default pose (30°, 30°) reads as the hand's place on the table, in cm
    expect(page.locator("#ed-hx")).to_have_value("11.8")
    expect(page.locator("#ed-hy")).to_have_value("34.5")
    expect(page.locator("#ed-advanced")).not_to_have_attribute("open", "")
    expect(page.locator("#ed-t1")).to_be_hidden()  # joint angles: only under Advanced
    expect(page.locator("#ed-table-note")).to_contain_text("No workspace is recorded")
    # typing a hand position: the service solves the joint angles
    page.fill("#ed-hx", "20")
    page.fill("#ed-hy", "30")
    expect(page.locator("#ed-t1")).not_to_have_value("30")
    page.click("#ed-advanced summary")
    expect(page.locator("#ed-t1")).to_be_visible()
    t1 = float(page.locator("#ed-t1").input_value())
    assert 10.0 < t1 < 30.0, t1
    # out of the arm's reach: said in cm, no result beside it
    page.fill("#ed-hx", "60")
    page.fill("#ed-hy", "0")
    expect(page.locator("#ed-feas")).to_contain_text("the arm reaches from 3.5 to 51.5 cm")
    expect(page.locator("#ed-result")).to_be_hidden()
    # a click on the table places the hand there
    box = page.locator("#ed-table").bounding_box()
    assert box is not None
    page.mouse.click(box["x"] + box["width"] * 0.55, box["y"] + box["height"] * 0.45)
    expect(page.locator("#ed-result")).to_be_visible()
    hx = float(page.locator("#ed-hx").input_value())
    hy = float(page.locator("#ed-hy").input_value())
    assert 0.0 < hx < 15.0, hx
    assert 25.0 < hy < 45.0, hy
    shot(page, "41-editor-hand-on-table")
    # back to the default reference point, and activate
    page.fill("#ed-hx", "11.8")
    page.fill("#ed-hy", "34.5")
    page.fill("#ed-kx", "300")
    page.fill("#ed-ky", "300")
    page.select_option("#ed-method", "hybrid")
    expect(page.locator("#ed-activate")).to_be_enabled()
    page.click("#ed-activate")
    expect(page.locator("#ed-save-msg")).to_have_text("Saved and activated.")

    # a session: record the workspace while the simulated patient reaches around
    page.click("#rx-start")
    expect(page.locator("#ws-record")).to_be_disabled()  # not armed yet
    page.click("[data-action=calibrate]")
    expect(page.locator("#ss-state")).to_have_text("calibrated")
    page.click("[data-action=recover]")
    expect(page.locator(".alarm")).to_have_count(0)
    for action, state in (("arm", "armed"), ("start", "running")):
        page.click(f"[data-action={action}]")
        expect(page.locator("#ss-state")).to_have_text(state)
    expect(page.locator("#ws-step")).to_contain_text("No workspace is recorded")
    page.click("#ws-record")
    expect(page.locator("#ws-msg")).to_contain_text("Recording: guide the patient's hand")
    page.select_option("#ex-kind", "reach")
    page.select_option("#ex-mode", "assist_as_needed")
    page.fill("#ex-n", "4")
    page.fill("#ex-dist", "9")
    page.fill("#ex-reps", "1")
    expect(page.locator("#ex-vp")).to_be_checked()
    page.click("#ex-start")
    expect(page.locator("#ex-msg")).to_contain_text("Started")
    trial = page.locator("#ex-trial")
    expect(trial).to_have_attribute("data-finished", "true", timeout=180_000)
    page.click("#ws-save")
    expect(page.locator("#ws-msg")).to_contain_text(re.compile(r"Saved\. Version 1, recorded"))
    expect(page.locator("#ws-msg")).to_contain_text("cm² from")
    page.locator("#ws-step").scroll_into_view_if_needed()
    shot(page, "42-session-workspace-recorded")
    page.click("[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended")

    # the editor draws it and refuses a hand position well outside it, in cm
    page.click("text=← Patient")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    expect(page.locator("#ed-table-note")).to_contain_text("Green: the patient's workspace")
    page.fill("#ed-hx", "-25")
    page.fill("#ed-hy", "30")
    expect(page.locator("#ed-feas")).to_contain_text(
        re.compile(r"lies \d+\.\d cm outside the patient's recorded workspace")
    )
    expect(page.locator("#ed-activate")).to_be_disabled()
    shot(page, "43-editor-outside-workspace")
    page.fill("#ed-hx", "11.8")
    page.fill("#ed-hy", "34.5")
    expect(page.locator("#ed-result")).to_be_visible()
    expect(page.locator("#ed-activate")).to_be_enabled()
