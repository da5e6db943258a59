"""The therapist's whole path through the dashboard, in headless Chromium, against a real
service on the simulated arm. Screenshots of every page go to artifacts/dashboard/."""

from __future__ import annotations

import csv
import io
import re
import time
from collections.abc import Iterator

import pytest
from playwright.sync_api import Page, expect

from tests.frontend.conftest import ARTIFACTS, LiveService, browser_page, shot

# The simulated arm answers within a cycle, but a loaded 2-core CI machine may take seconds.
expect.set_options(timeout=30_000)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last") as pg:
        yield pg


def _number(text: str, pattern: str) -> float:
    m = re.search(pattern, text)
    assert m, (pattern, text)
    return float(m.group(1))


def test_therapist_session_end_to_end(page: Page, live_service: LiveService) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/")
    expect(page.locator("#login-user")).to_be_visible()
    shot(page, "01-login")

    # a wrong password is refused with the service's own words
    page.fill("#login-user", user)
    page.fill("#login-pass", "not-the-password")
    page.click("#login-go")
    expect(page.locator("#login-msg")).to_have_text("wrong user name or password")

    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")

    # create a patient
    page.click("#pt-new")
    page.select_option("#new-side", "left")
    page.fill("#new-notes", "week 3, right-handed")
    page.fill("#new-kmax", "2500")
    shot(page, "02-patients-new")
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    code = page.locator("h1").inner_text().removeprefix("Patient ")

    # an infeasible prescription says why, with the limit and the bound
    page.fill("#ed-kx", "9000")
    violation = page.locator(".violations li[data-limit='endpoint_stiffness']")
    expect(violation).to_contain_text("exceeds the cap")
    expect(violation).to_contain_text("5000 N/m")
    expect(page.locator("#ed-activate")).to_be_disabled()
    shot(page, "03-prescription-infeasible")

    # a feasible one is activated
    page.fill("#ed-kx", "1500")
    page.fill("#ed-ky", "1500")
    page.select_option("#ed-method", "hybrid")
    expect(page.locator("#ed-feas")).to_have_class(re.compile("feasible"))
    expect(page.locator("#ed-kt1")).to_have_text("113.4 N·m/rad")
    expect(page.locator("#ed-activate")).to_be_enabled()
    page.click("#ed-activate")
    expect(page.locator("#ed-save-msg")).to_have_text("Saved and activated.")
    expect(page.locator("#rx-rows")).to_contain_text("active")
    shot(page, "04-patient")

    # a session: calibrate, arm, run
    page.click("#rx-start")
    expect(page.locator("#ss-estop")).to_be_visible()
    for action, state in (("calibrate", "calibrated"), ("arm", "armed"), ("start", "running")):
        page.click(f"[data-action={action}]")
        expect(page.locator("#ss-state")).to_have_text(state)
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", "stiffness_hybrid")
    expect(page.locator("#ss-lease")).to_contain_text("holds control")
    expect(page.locator("#ss-device-estop")).to_have_text("none on this robot")  # simulator

    # live values change while the simulated patient hand pushes along +Y with 15 N
    expect(page.locator("#ss-p")).to_be_visible()
    y_before = _number(page.locator("#ss-p").inner_text(), r"y (-?[\d.]+) mm")
    page.fill("#ss-push", "15")
    page.click("#ss-push-go")
    expect(page.locator("#ss-f")).to_contain_text("-15.", timeout=30_000)
    page.wait_for_timeout(1000)
    y_after = _number(page.locator("#ss-p").inner_text(), r"y (-?[\d.]+) mm")
    # 15 N on 1500 N/m: 10 mm
    assert y_after - y_before == pytest.approx(10.0, abs=2.0)
    shot(page, "05-session-running")

    # e-stop from the keyboard: the arm is in the safe state, the session stopped, and the page
    # says what to do, with the way back's buttons enabled one at a time, in order
    # (the simulated hand lets go first: its push is a constant force, which on the limp arm
    # after an e-stop would carry it past its virtual walls, where arming is refused)
    page.fill("#ss-push", "0")
    page.click("#ss-push-go")
    expect(page.locator("#ss-f")).not_to_contain_text("-15.", timeout=30_000)
    page.keyboard.press("Escape")
    expect(page.locator("#ss-state")).to_have_text("stopped (motion ended)")
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", "safe", timeout=30_000)
    expect(page.locator("#ss-mode")).to_contain_text("Safe state")
    expect(page.locator("#ss-armed")).to_contain_text("not armed")
    expect(page.locator("#ss-stopped")).to_have_text(
        f"Stopped — e-stop by {user}. Acknowledge the alarm, then arm to continue."
    )
    ack, arm, resume = (
        page.locator(f"#ss-actions [data-action={a}]") for a in ("recover", "arm", "resume")
    )
    expect(ack).to_be_enabled()
    expect(arm).to_be_disabled()
    expect(resume).to_be_disabled()
    shot(page, "06-session-estopped")
    _until_still(page)
    ack.click()
    expect(page.locator("#ss-state")).to_have_text("calibrated", timeout=30_000)
    expect(page.locator("#ss-stopped")).to_contain_text("Alarm acknowledged: arm to continue.")
    expect(ack).to_be_disabled()
    expect(arm).to_be_enabled()
    expect(resume).to_be_disabled()
    arm.click()
    expect(page.locator("#ss-state")).to_have_text("armed", timeout=30_000)
    expect(resume).to_be_enabled()
    expect(arm).to_be_disabled()
    resume.click()
    expect(page.locator("#ss-state")).to_have_text("running", timeout=30_000)
    expect(page.locator("#ss-mode")).to_have_attribute(
        "data-mode", "stiffness_hybrid", timeout=30_000
    )
    expect(page.locator("#ss-stopped")).to_have_count(0)
    page.click("[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended", timeout=30_000)

    # the session is in the history, with a downloadable CSV
    page.click("text=History")
    expect(page.locator("h1")).to_have_text(f"History of {code}")
    row = page.locator("#hs-rows tr").first
    expect(row).to_contain_text("ended")
    expect(row).to_contain_text(f"stopped 1× (last: e-stop by {user})")
    with page.expect_download() as dl:
        row.locator("a[data-csv]").click()
    text = open(dl.value.path(), encoding="utf-8").read()  # noqa: SIM115
    rows = list(csv.DictReader(io.StringIO(text)))
    assert len(rows) > 100
    assert "force_n_2" in rows[0]
    assert min(float(r["force_n_2"]) for r in rows) < -10.0  # the push is in the recording
    row.locator("[data-plot]").click()
    expect(page.locator("#hs-plot-msg")).to_contain_text("samples recorded")
    shot(page, "07-history")

    # the workspace maps
    page.click("nav >> text=Maps")
    expect(page.locator("#mp-msg")).to_contain_text("Drawn:")
    shot(page, "08-maps")

    # log out: back to the login page, and nothing sensitive left in storage
    page.click("#logout")
    expect(page.locator("#login-user")).to_be_visible()
    assert page.evaluate("localStorage.length + sessionStorage.length") == 0
    page.goto(live_service.base_url + "/#/patients")
    expect(page.locator("#login-user")).to_be_visible()


def test_expired_session_returns_to_login(page: Page, live_service: LiveService) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.context.clear_cookies()  # as if the token expired
    page.click("nav >> text=Patients")
    page.evaluate("location.hash = '#/patients/00000000-0000-0000-0000-000000000000'")
    expect(page.locator("#login-user")).to_be_visible()
    expect(page.locator(".login")).to_contain_text("Your session has ended")
    shot(page, "09-expired")


def test_validation_run_from_the_dashboard(page: Page, live_service: LiveService) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.click("nav >> text=Validation")
    expect(page.locator("h1")).to_have_text("Stiffness validation")
    page.select_option("#vl-method", "hybrid")
    page.fill("#vl-k", "1500")
    page.fill("#vl-poses", "30 30")
    page.fill("#vl-step", "10")
    page.fill("#vl-cycles", "1")
    page.click("#vl-start")
    row = page.locator("#vl-rows tr").first
    expect(row.locator("[data-status]")).to_have_text("complete", timeout=240_000)
    expect(row.locator("progress")).to_have_attribute("value", "1")
    shot(page, "10-validation")
    with page.context.expect_page() as report_page:
        row.locator("[data-report]").click()
    report = report_page.value
    report.wait_for_load_state()
    assert "data:image/png;base64," in report.content()
    report.screenshot(path=str(ARTIFACTS / "11-validation-report.png"), full_page=True)


def _until_still(page: Page, timeout_s: float = 60.0) -> None:
    """Wait until the endpoint reading stays the same over half a second (a deadline, not a
    speed)."""
    deadline = time.monotonic() + timeout_s
    last = None
    while time.monotonic() < deadline:
        now = page.locator("#ss-p").inner_text()
        if now == last:
            return
        last = now
        page.wait_for_timeout(500)
    raise AssertionError("the arm did not come to rest")
