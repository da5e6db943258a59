"""A real service on the simulated arm, and Debian's headless Chromium driven by Playwright."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import Page, sync_playwright

from tests.live_service import running_service

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "dashboard"
THERAPIST = ("therapist1", "therapist-password-1")


@dataclass(frozen=True)
class LiveService:
    base_url: str
    therapist: tuple[str, str]


@pytest.fixture(scope="session")
def chromium_path() -> str:
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI") == "true":
            pytest.fail("Chromium is missing in CI: .ci/run must install Debian's chromium")
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    return CHROMIUM


@pytest.fixture(scope="session")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """The real service on the simulated arm, with one therapist account."""
    data = tmp_path_factory.mktemp("service-data")
    with running_service(data, users=[(*THERAPIST, "therapist")]) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@contextmanager
def browser_page(chromium_path: str, last_shot: str) -> Iterator[Page]:
    """A Chromium page (1280x900, downloads on) that fails the test on any uncaught page
    error, and leaves a full-page screenshot ``<last_shot>.png`` in ARTIFACTS at the end."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        context = browser.new_context(
            viewport={"width": 1280, "height": 900}, accept_downloads=True
        )
        pg = context.new_page()
        errors: list[str] = []
        pg.on("pageerror", lambda e: errors.append(str(e)))
        pg.set_default_timeout(60_000)  # a deadline for a loaded machine, not a speed
        try:
            yield pg
        finally:
            pg.screenshot(path=str(ARTIFACTS / f"{last_shot}.png"), full_page=True)
            end_held_session(pg)
            browser.close()
        assert errors == [], errors


END_HELD_SESSION = """async () => {
  const robot = await fetch("/api/robot", {credentials: "same-origin"});
  if (!robot.ok) return "no robot status: " + robot.status;
  const id = (await robot.json()).active_session_id;
  if (!id) return "none held";
  const r = await fetch(`/api/sessions/${id}/end`, {method: "POST", credentials: "same-origin",
    headers: {Accept: "application/json"}});
  return `session ${id}: ${r.status}`;
}"""


def end_held_session(page: Page) -> None:
    """End the session this page's login holds, as the therapist would before leaving: the
    next test's session takes the robot at once instead of after the lease timeout. A page
    that never logged in, or holds nothing, is left as it is."""
    if page.is_closed() or not page.url.startswith("http"):
        return
    with contextlib.suppress(PlaywrightError):  # gone or navigating: its lease runs out
        page.evaluate(END_HELD_SESSION)


def shot(page: Page, name: str) -> None:
    """A full-page screenshot ``<name>.png`` in ARTIFACTS."""
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)
