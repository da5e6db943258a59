"""A real service on the simulated arm, and Debian's headless Chromium driven by Playwright."""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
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
            browser.close()
        assert errors == [], errors


def shot(page: Page, name: str) -> None:
    """A full-page screenshot ``<name>.png`` in ARTIFACTS."""
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)
