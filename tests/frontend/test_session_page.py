"""The session page in headless Chromium against a real service on the simulated arm (issue 14):
the e-stop bar stays visible and on top at every scroll position and width, Esc e-stops from
any focus, a new session's first seconds say what to do next, and the control lease follows the
page's liveness (a frozen page loses it, a live one keeps it). Screenshots of the three widths
go to artifacts/dashboard/."""

from __future__ import annotations

import json
import re
import time
from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import Page, Route, expect

from tests.frontend.conftest import ARTIFACTS, THERAPIST, LiveService, browser_page, shot
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(600)
# generous: a loaded 2-core machine answers slowly (the lease tests wait on conditions only)
expect.set_options(timeout=60_000)

# A lease short enough that a frozen page loses it within the test, long enough that a live
# page on a loaded 2-core machine (browser, service, control process and other work) is not
# starved past it; the heartbeat Worker scales to it.
LEASE_TIMEOUT_S = 12.0
WIDTHS = ((1366, 850), (1024, 768), (768, 1024))
STAND_IN = "<!doctype html><title>3D view</title><p>3D view stand-in</p>"


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """A service of this module's own, with a short lease timeout."""
    data = tmp_path_factory.mktemp("session-page-data")
    env = {"REHAB_LEASE_TIMEOUT_S": str(LEASE_TIMEOUT_S)}
    with running_service(data, users=[(*THERAPIST, "therapist")], env=env) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-session-page") as pg:
        pg.set_default_timeout(60_000)
        yield pg


def _stand_in_viewer(page: Page) -> None:
    """The 3D view's iframe gets a static page: the layout is the real one (the panel and its
    iframe are there), without software WebGL loading this machine (the 3D view's own cost is
    measured elsewhere)."""

    def fulfil(route: Route) -> None:
        route.fulfill(status=200, content_type="text/html", body=STAND_IN)

    page.route(re.compile(r".*/viewer/.*"), fulfil)


def _new_session(page: Page, live: LiveService) -> str:
    """Log in, create a patient with an active prescription, open a new session; its id."""
    user, password = live.therapist
    page.goto(live.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.click("#pt-new")
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    page.fill("#ed-kx", "1500")
    page.fill("#ed-ky", "1500")
    page.select_option("#ed-method", "hybrid")
    expect(page.locator("#ed-activate")).to_be_enabled()
    page.click("#ed-activate")
    expect(page.locator("#ed-save-msg")).to_have_text("Saved and activated.")
    page.click("#rx-start")
    expect(page.locator("#ss-estop")).to_be_visible()
    m = re.search(r"#/sessions/([0-9a-f-]+)$", page.url)
    assert m, page.url
    return m.group(1)


def _run(page: Page) -> None:
    """Calibrate, acknowledge whatever an earlier e-stop latched, arm, start."""
    page.click("[data-action=calibrate]")
    expect(page.locator("#ss-state")).to_have_text("calibrated")
    page.click("[data-action=recover]")
    expect(page.locator(".alarm")).to_have_count(0)
    for action, state in (("arm", "armed"), ("start", "running")):
        page.click(f"[data-action={action}]")
        expect(page.locator("#ss-state")).to_have_text(state)


def _session_json(page: Page, session_id: str) -> dict[str, Any]:
    text = page.evaluate(
        "id => fetch(`/api/sessions/${id}`, {credentials: 'same-origin'}).then(r => r.text())",
        session_id,
    )
    data: dict[str, Any] = json.loads(text)
    return data


BAR_PROBE = """() => {
  const b = document.getElementById("ss-estop").getBoundingClientRect();
  const cx = b.left + b.width / 2, cy = b.top + b.height / 2;
  const top = document.elementFromPoint(cx, cy);
  return { left: b.left, top: b.top, right: b.right, bottom: b.bottom, width: b.width,
    height: b.height, vw: document.documentElement.clientWidth,
    vh: document.documentElement.clientHeight, scrollY: window.scrollY,
    onTop: top !== null && top.closest("#ss-estop") !== null,
    topIs: top === null ? null : top.tagName + "#" + top.id + "." + top.className };
}"""

SCROLL_TARGETS = """() => {
  const ys = [0];
  for (const s of document.querySelectorAll("#view section.panel")) {
    if (s.offsetParent !== null) ys.push(s.getBoundingClientRect().top + window.scrollY);
  }
  ys.push(document.documentElement.scrollHeight);
  return ys;
}"""


def _frame(page: Page) -> None:
    """Wait until the browser has laid out and painted what the last script changed."""
    page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")


def test_estop_bar_is_visible_and_on_top_everywhere(page: Page, live_service: LiveService) -> None:
    _stand_in_viewer(page)
    _new_session(page, live_service)
    expect(page.locator("#ss-viewer-panel")).to_be_visible()  # the stand-in 3D view is laid out
    for width, height in WIDTHS:
        page.set_viewport_size({"width": width, "height": height})
        _frame(page)
        page_h = page.evaluate("() => document.documentElement.scrollHeight")
        assert page_h > 2 * height, (width, height, page_h)  # a page that really scrolls
        targets: list[float] = page.evaluate(SCROLL_TARGETS)
        assert len(targets) >= 7, targets
        seen: set[int] = set()
        for y in targets:
            page.evaluate("y => window.scrollTo(0, y)", y)
            _frame(page)
            p = page.evaluate(BAR_PROBE)
            seen.add(round(p["scrollY"]))
            where = (width, height, y, p)
            assert p["left"] >= 0, where
            assert p["right"] <= p["vw"], where
            assert p["top"] >= 0, where
            assert p["bottom"] <= p["vh"], where
            assert p["onTop"], where
            assert p["width"] >= 200, where  # large
            assert p["height"] >= 72, where
        assert len(seen) >= 5, (width, height, sorted(seen))  # distinct scroll positions
        # the bar does not hide content: a section scrolled to (or a control focused) lands
        # below it, thanks to the page's scroll padding
        for sel in ("#ex-panel", "#ss-ev-title", "#ss-fd"):
            page.evaluate("s => document.querySelector(s).scrollIntoView()", sel)
            _frame(page)
            gap = page.evaluate(
                "s => document.querySelector(s).getBoundingClientRect().top"
                " - document.getElementById('ss-bar').getBoundingClientRect().bottom",
                sel,
            )
            assert gap >= 0, (width, sel, gap)
        page.evaluate("() => window.scrollTo(0, document.documentElement.scrollHeight)")
        _frame(page)
        page.evaluate("() => document.activeElement && document.activeElement.blur()")
        page.locator("#ex-kind").focus()
        _frame(page)
        gap = page.evaluate(
            "() => document.getElementById('ex-kind').getBoundingClientRect().top"
            " - document.getElementById('ss-bar').getBoundingClientRect().bottom"
        )
        assert gap >= 0, (width, "focus", gap)
        page.evaluate("() => window.scrollTo(0, 0)")
        _frame(page)
        name = f"30-session-bar-{width}x{height}"
        page.screenshot(path=str(ARTIFACTS / f"{name}.png"))
        page.evaluate("() => document.getElementById('ex-panel').scrollIntoView()")
        _frame(page)
        page.screenshot(path=str(ARTIFACTS / f"{name}-scrolled.png"))


def test_first_seconds_say_what_to_do_next(page: Page, live_service: LiveService) -> None:
    _stand_in_viewer(page)
    _new_session(page, live_service)
    # the socket is open and there is no robot state yet: the page says what to do next
    expect(page.locator("#ss-conn")).to_have_text("connected")
    expect(page.locator("#ss-mode")).to_have_text("Calibrate to take control")
    expect(page.locator("#ss-live")).to_contain_text("Calibrate to take control")
    expect(page.locator("#ss-lease")).to_have_text(
        "Calibrate to take control of the robot. Until then nothing moves."
    )
    expect(page.locator("#ss-state")).to_have_text("created")
    expect(page.locator("#ex-why")).to_have_text(
        "Calibrate, arm and start the session to run an exercise."
    )
    for sel in ("#ss-bar", "#ss-live", "#ss-lease", "#ss-actions"):
        text = page.locator(sel).inner_text()
        assert "—" not in text, (sel, text)
        assert "connecting" not in text, (sel, text)
        assert "does not hold" not in text, (sel, text)
    shot(page, "31-session-first-seconds")
    # once calibrated, the page holds the robot and shows its live state
    page.click("[data-action=calibrate]")
    expect(page.locator("#ss-state")).to_have_text("calibrated")
    expect(page.locator("#ss-conn")).to_have_text("live")
    expect(page.locator("#ss-lease")).to_contain_text("holds control")
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", re.compile(r".+"))
    page.click("[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended")


def test_escape_estops_from_any_focus(page: Page, live_service: LiveService) -> None:
    _stand_in_viewer(page)
    _new_session(page, live_service)
    _run(page)
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", "stiffness_hybrid")

    def press_escape_in(focus: str) -> None:
        if focus == "canvas":
            page.locator("#ss-ft").click()  # a plot: the focus goes to the page
        elif focus == "body":
            page.evaluate("() => document.activeElement && document.activeElement.blur()")
        else:
            page.locator(focus).focus()
            assert page.evaluate("s => document.activeElement === document.querySelector(s)", focus)
        with page.expect_response(
            lambda r: r.url.endswith("/estop") and r.request.method == "POST", timeout=30_000
        ) as resp:
            page.keyboard.press("Escape")
        assert resp.value.status == 200, (focus, resp.value.status)

    # the first, from a number input, while running: the arm goes to the safe state
    press_escape_in("#ss-push")
    expect(page.locator("#ss-state")).not_to_have_text("running")
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", "safe")
    # and from every other kind of focus on the page
    for focus in ("#ex-kind", "#ex-dist", "#ss-push-go", "#ss-estop", "canvas", "body"):
        press_escape_in(focus)
    shot(page, "32-session-escape")


def test_frozen_page_loses_the_lease(page: Page, live_service: LiveService) -> None:
    _stand_in_viewer(page)
    session_id = _new_session(page, live_service)
    _run(page)
    expect(page.locator("#ss-lease")).to_contain_text(f"lease {LEASE_TIMEOUT_S:.1f} s")
    # the main thread does nothing else for three lease timeouts: the Worker's pings go
    # unanswered, it withholds the heartbeat, the service lets the lease expire
    freeze_ms = 3 * LEASE_TIMEOUT_S * 1000
    page.evaluate(
        "ms => { const t = performance.now(); while (performance.now() - t < ms) {} }", freeze_ms
    )
    expect(page.locator("#ss-state")).to_have_text("aborted")
    expect(page.locator("#ss-actions")).to_contain_text("control lease lost")
    s = _session_json(page, session_id)
    assert s["state"] == "aborted", s
    assert "control lease lost" in s["abort_reason"], s["abort_reason"]
    assert s["holds_robot"] is False, s
    expect(page.locator("#ss-mode")).to_have_attribute("data-mode", "safe")
    shot(page, "33-session-lease-lost")


def test_live_page_keeps_the_lease(page: Page, live_service: LiveService) -> None:
    _stand_in_viewer(page)
    session_id = _new_session(page, live_service)
    _run(page)
    # at rest the force plots do not blow the noise up to their full height (4 N at least)
    for plot in ("#ss-ft", "#ss-fd"):
        expect(page.locator(plot)).to_have_attribute("data-y-range", re.compile(r"."))
        y0, y1 = map(float, page.locator(plot).get_attribute("data-y-range").split(","))  # type: ignore[union-attr]
        assert y1 - y0 >= 4.0 - 1e-9, (plot, y0, y1)
    beats: list[float] = []
    page.on(
        "request",
        lambda r: beats.append(time.monotonic()) if r.url.endswith("/heartbeat") else None,
    )
    # a busy page: 150 ms chunks of work with short breaks, for five lease timeouts
    keep_s = 5 * LEASE_TIMEOUT_S
    page.evaluate(
        """ms => { const end = performance.now() + ms;
          const chunk = () => { const t = performance.now(); while (performance.now() - t < 150) {}
            if (performance.now() < end) setTimeout(chunk, 30); };
          chunk(); }""",
        keep_s * 1000,
    )
    t_end = time.monotonic() + keep_s
    while time.monotonic() < t_end:
        page.wait_for_timeout(500)
    s = _session_json(page, session_id)
    assert s["state"] == "running", (s["state"], s["abort_reason"], len(beats))
    assert s["holds_robot"] is True, s["abort_reason"]
    expect(page.locator("#ss-lease")).to_contain_text("holds control")
    assert len(beats) >= 5, beats  # the heartbeats kept flowing
    page.click("[data-action=end]")
    expect(page.locator("#ss-state")).to_have_text("ended")
