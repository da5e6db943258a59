"""The session page when the control process dies (headless Chromium, a real service on the
simulated arm, a real ``kill -9``): the status says the robot connection is lost and is being
restarted — never "armed" from a dead process — and reads right again once a new control
process runs."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.backend.app.conftest import PRESCRIPTION
from tests.backend.app.test_supervision import control_pid, service_pid, wait_for
from tests.frontend.conftest import THERAPIST, LiveService, browser_page, shot
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(900)

expect.set_options(timeout=90_000)


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """A service of this module's own (its control process is killed), slow to restart so
    that the page's state while it is down can be seen whatever the machine's speed."""
    data = tmp_path_factory.mktemp("lost-service-data")
    env = {
        "REHAB_CONTROL_RESTART_DELAY_S": "5",
        "REHAB_CONTROL_RESTART_DELAY_MAX_S": "5",
        # The embedded 3D view stalls a page with software WebGL (issue 14, item 1) long enough
        # to lose the lease; this test is about the status text, not the 3D view.
        "REHAB_VIEWER": "false",
        "REHAB_LEASE_TIMEOUT_S": "30",
    }
    with running_service(
        data, users=[(*THERAPIST, "therapist")], env=env, start_timeout_s=300
    ) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-connection-lost") as pg:
        pg.set_default_timeout(90_000)  # a loaded 2-core machine: waits, not speed
        yield pg


def test_the_session_page_says_the_robot_connection_is_lost(
    page: Page, live_service: LiveService
) -> None:
    url = live_service.base_url
    user, password = live_service.therapist
    with httpx.Client(base_url=url, timeout=30) as c:
        t = c.post("/api/auth/token", data={"username": user, "password": password}).json()
        h = {"Authorization": f"Bearer {t['access_token']}"}
        patient = c.post("/api/patients", json={"affected_side": "left"}, headers=h).json()["id"]
        rx = c.post(f"/api/patients/{patient}/prescriptions", json=PRESCRIPTION, headers=h)
        rx.raise_for_status()
        sid = c.post(
            f"/api/patients/{patient}/sessions",
            json={"prescription_id": rx.json()["id"]},
            headers=h,
        ).json()["id"]

    page.goto(url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.goto(f"{url}/#/sessions/{sid}")
    page.click("[data-action=calibrate]")
    expect(page.locator("#ss-state")).to_have_text("calibrated")
    page.click("[data-action=recover]")  # a loaded machine may have latched an overrun
    expect(page.locator("#ss-msg")).to_have_text("Acknowledge alarms: done.")
    for action, state in (("arm", "armed"), ("start", "running")):
        page.click(f"[data-action={action}]")
        expect(page.locator("#ss-state")).to_have_text(state)
    expect(page.locator("#ss-armed")).to_contain_text("armed; calibrated")

    victim = wait_for("the control process", lambda: control_pid(service_pid(url)))
    os.kill(victim, signal.SIGKILL)

    expect(page.locator("#ss-armed")).to_contain_text("robot connection lost — restarting")
    expect(page.locator("#ss-armed")).not_to_contain_text("armed;")
    expect(page.locator("#ss-mode")).to_have_text("Robot connection lost — restarting")
    expect(page.locator("#ss-state")).to_have_text("aborted")
    shot(page, "connection-lost")

    # a new control process: the page shows its state (off, not calibrated, the alarm latched)
    expect(page.locator("#ss-armed")).to_have_text("not armed; not calibrated", timeout=90_000)
    expect(page.locator(".alarm")).to_contain_text("control_process_lost")
