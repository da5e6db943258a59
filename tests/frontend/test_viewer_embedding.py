"""The session page's 3D view under software WebGL, in headless Chromium (``--disable-gpu``:
SwiftShader) against a real service on the simulated arm.

- The page recognises the software renderer and shows the 2D view of the arm instead, drawn
  from its own live stream; the 3D view's page is not loaded (the property that keeps the
  page's main thread free: the 3D view is never fetched, so it cannot stall it).
- Esc with the focus inside the 3D view (the iframe, loaded on request) latches the control
  process's e-stop, as the E-STOP button does.

Both wait on conditions, never on the machine's speed. The service here has a 60 s lease
timeout: loading the 3D view under software WebGL may stall the page for tens of seconds
(what the 2D view avoids), and the Esc test is about the key, not about the lease.
"""

from __future__ import annotations

import re
import time
from collections.abc import Iterator

import httpx
import pytest
from playwright.sync_api import Page, expect

from tests.frontend.conftest import THERAPIST, LiveService, browser_page, shot
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(420)

expect.set_options(timeout=60_000)

PRESCRIPTION = {
    "q_rad": [0.5235987755982988, 0.5235987755982988],
    "kx_n_per_m": 1500.0,
    "ky_n_per_m": 1500.0,
    "displacement_m": [0.03, 0.0],
    "method": "hybrid",
    "activate": True,
}


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    data = tmp_path_factory.mktemp("viewer-embedding-data")
    with running_service(
        data, users=[(*THERAPIST, "therapist")], env={"REHAB_LEASE_TIMEOUT_S": "60"}
    ) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-viewer-embedding") as pg:
        pg.set_default_timeout(120_000)  # a loaded 2-core machine: actions wait, never race
        yield pg


def _api(live_service: LiveService) -> httpx.Client:
    c = httpx.Client(base_url=f"{live_service.base_url}/api", timeout=30, trust_env=False)
    user, password = live_service.therapist
    r = c.post("/auth/token", data={"username": user, "password": password})
    r.raise_for_status()
    c.cookies.clear()
    c.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
    return c


def _new_session(api: httpx.Client) -> str:
    pid = api.post("/patients", json={"affected_side": "right"}).json()["id"]
    rx = api.post(f"/patients/{pid}/prescriptions", json=PRESCRIPTION).json()
    r = api.post(f"/patients/{pid}/sessions", json={"prescription_id": rx["id"]})
    r.raise_for_status()
    return str(r.json()["id"])


def _open_session(page: Page, live_service: LiveService, sid: str) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.goto(f"{live_service.base_url}/#/sessions/{sid}")
    expect(page.locator("#ss-state")).to_have_text("created")


def _calibrate(page: Page) -> None:
    page.click("[data-action=calibrate]")
    expect(page.locator("#ss-state")).to_have_text("calibrated")
    if page.locator("[data-ack]").count():  # an e-stop of an earlier test is still latched
        page.click("[data-ack]")
        expect(page.locator(".alarm")).to_have_count(0)


def test_software_webgl_shows_the_2d_view_and_never_loads_the_3d_view(
    page: Page, live_service: LiveService
) -> None:
    api = _api(live_service)
    sid = _new_session(api)
    viewer_requests: list[str] = []
    # (a page of the 3D view loaded anywhere, e.g. into its iframe; the panel's availability
    # probe is a HEAD of /viewer/ that does not follow its redirect)
    page.on(
        "request",
        lambda r: (
            viewer_requests.append(r.url)
            if "/viewer/view" in r.url and r.resource_type == "document"
            else None
        ),
    )
    _open_session(page, live_service, sid)
    renderer = page.evaluate(
        """() => { const gl = document.createElement('canvas').getContext('webgl');
          const x = gl && gl.getExtension('WEBGL_debug_renderer_info');
          return x ? gl.getParameter(x.UNMASKED_RENDERER_WEBGL) : ''; }"""
    )
    assert "SwiftShader" in renderer, renderer  # what --disable-gpu gives: software WebGL

    panel = page.locator("#ss-viewer-panel")
    expect(panel).to_be_visible()
    expect(panel).to_have_attribute("data-view", "2d")
    expect(panel).to_have_attribute("data-reason", "software-webgl")
    expect(panel).to_have_attribute("data-renderer", re.compile("SwiftShader"))
    expect(page.locator("#ss-viewer-why")).to_contain_text("without a graphics card")
    _calibrate(page)
    for action, state in (("arm", "armed"), ("start", "running")):
        page.click(f"[data-action={action}]")
        expect(page.locator("#ss-state")).to_have_text(state)
    panel.scroll_into_view_if_needed()
    arm = page.locator("#ss-arm2d")
    expect(arm).to_be_visible()
    expect(arm).to_have_attribute("data-drawn", "arm")  # drawn from the live stream
    frames = int(arm.get_attribute("data-frames") or "0")
    # The simulated hand pushes (clicked in place: scrolling to the button would take the
    # 2D view out of sight, where it does not draw): the arm moves, the view redraws.
    page.evaluate("() => document.querySelector('#ss-push-go').click()")
    expect(arm).not_to_have_attribute("data-frames", str(frames))
    shot(page, "30-session-2d-arm-view")

    # The 3D view was never fetched: its iframe has no page, and no request went to it.
    iframe = page.locator("#ss-viewer")
    assert iframe.get_attribute("src") is None
    expect(iframe).to_be_hidden()
    assert viewer_requests == []
    page.click("[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended")


def test_escape_inside_the_3d_view_latches_the_estop(page: Page, live_service: LiveService) -> None:
    api = _api(live_service)
    sid = _new_session(api)
    _open_session(page, live_service, sid)
    _calibrate(page)  # the control process reports state from here on
    expect(page.locator("#ss-viewer-panel")).to_have_attribute("data-view", "2d")
    page.click("#ss-viewer-3d-anyway")
    expect(page.locator("#ss-viewer-panel")).to_have_attribute("data-view", "3d")
    view = page.frame_locator("#ss-viewer")
    # The view is up: its own E-STOP button is drawn (loading it may take a while here).
    expect(view.get_by_text("E-STOP — stop the arm").first).to_be_visible(timeout=180_000)
    # The focus moves into the view as by the Tab key (a click on the canvas waits on its
    # software-GL frames here for minutes, which is this machine, not the behaviour tested).
    page.locator("#ss-viewer").focus()
    assert page.evaluate("() => document.activeElement && document.activeElement.id") == (
        "ss-viewer"
    )
    assert (
        page.frame_locator("#ss-viewer")
        .locator("body")
        .evaluate("(b) => b.ownerDocument.hasFocus()")
    )
    expect(page.locator(".alarm")).to_have_count(0)

    page.keyboard.press("Escape")  # delivered to the focused frame, not to the session page

    expect(view.locator("#rehab-estop-note")).to_contain_text("E-stop sent")
    # The control process latched its e-stop (the page's alarm comes from its live state) and
    # went to the safe state; the service recorded it for the session.
    expect(page.locator("#ss-alarms")).to_contain_text("estop", timeout=60_000)
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", "safe")
    deadline = time.monotonic() + 60.0
    while True:
        events = api.get(f"/sessions/{sid}/events").json()
        text = " ".join(f"{e['kind']} {e['message']}" for e in events)
        if re.search(r"e-stop", text, re.I) or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    assert re.search(r"e-stop", text, re.I), text
    shot(page, "31-session-estop-from-3d-view")
