"""The prescription editor tells the truth, in headless Chromium against the real service: the
calculator starts on the hybrid method, the feasibility line says how accurate the rendering
is (and is not a plain "Feasible" when the stiffness is far from the prescription), and after
an input the service refuses or an invalid one no earlier result stays on the page.
Screenshots go to artifacts/dashboard/ and /tmp/clinic-shots/."""

from __future__ import annotations

import re
from collections.abc import Iterator

import pytest
from playwright.sync_api import Page, expect

from tests.frontend.conftest import THERAPIST, LiveService, browser_page, shot
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(600)
expect.set_options(timeout=60_000)


@pytest.fixture(scope="module")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """A service of this module's own (a loaded machine can take minutes to start one)."""
    data = tmp_path_factory.mktemp("editor-service-data")
    with running_service(data, users=[(*THERAPIST, "therapist")], start_timeout_s=300) as base:
        yield LiveService(base_url=base, therapist=THERAPIST)


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-editor") as pg:
        pg.set_default_timeout(60_000)
        yield pg


def _worst_error_pct(page: Page) -> str:
    """The number the 'worst direction error' line shows, as text ("91.6")."""
    text = page.locator("#ed-numbers dt:text('worst direction error') + dd").inner_text()
    m = re.fullmatch(r"([\d.]+) %", text)
    assert m is not None, text
    return m.group(1)


def test_the_calculator_says_how_accurate_and_shows_nothing_stale(
    page: Page, live_service: LiveService
) -> None:
    user, password = live_service.therapist
    page.goto(live_service.base_url + "/#/login")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    expect(page.locator("#pt-rows")).not_to_contain_text("Loading")  # its request is done
    page.goto(live_service.base_url + "/#/calculator")

    # Hybrid by default: exact in every direction.
    expect(page.locator("#ed-method")).to_have_value("hybrid")
    feas = page.locator("#ed-feas")
    expect(feas).to_have_attribute("data-verdict", "exact")
    expect(feas).to_contain_text("Feasible")
    expect(feas).to_contain_text("exactly in every direction")
    shot(page, "editor-1-hybrid-exact")

    # paper, an ellipse 2500 x 600 N/m at 45 deg: far from what was asked in most directions.
    page.select_option("#ed-method", "paper")
    page.select_option("#ed-shape", "ellipse")
    page.fill("#ed-kmaj", "2500")
    page.fill("#ed-kmin", "600")
    page.fill("#ed-angle", "45")
    expect(feas).to_have_attribute("data-verdict", "far")
    expect(feas.locator(".badge")).to_have_text("Far from the prescription")
    expect(feas.locator(".badge")).to_have_class(re.compile("warn"))
    pct = _worst_error_pct(page)
    expect(feas).to_contain_text(
        f"exact only along the predicted movement: up to {pct} % off in other directions"
    )
    expect(feas).to_contain_text("The hybrid method renders every direction.")
    shot(page, "editor-2-paper-far")

    # A predicted endpoint out of reach: the error, and no result of the earlier input.
    page.fill("#ed-dx", "300")
    expect(page.get_by_test_id("mapper-error")).to_contain_text("is outside the workspace")
    expect(page.locator("#ed-result")).to_be_hidden()
    expect(page.locator("#ed-profile-panel")).to_be_hidden()
    expect(page.locator("#ed-numbers")).to_be_hidden()
    expect(page.locator("#ed-svg")).to_be_hidden()
    shot(page, "editor-3-unreachable")

    # Back in reach: the results come back, for these inputs.
    page.fill("#ed-dx", "0")
    expect(page.locator("#ed-result")).to_be_visible()
    expect(page.locator("#ed-numbers")).to_contain_text("2500 × 600 N/m at 45°")

    # Invalid numbers are named in words (not the service's field names), results hidden.
    page.select_option("#ed-shape", "axes")
    page.fill("#ed-kx", "-5")
    expect(feas).to_have_text("A stiffness must be more than 0 N/m: k_x.")
    expect(page.locator("#ed-result")).to_be_hidden()
    page.fill("#ed-kx", "")
    expect(feas).to_have_text("Enter a number for k_x.")
    expect(feas).not_to_contain_text("kx_n_per_m")
    page.fill("#ed-kx", "1500")
    page.select_option("#ed-method", "secant")
    expect(feas).to_have_attribute("data-verdict", re.compile("approximate|far"))
    expect(feas).to_contain_text("exact only along the predicted movement")
    expect(page.locator("#ed-result")).to_be_visible()


def test_the_patient_page_fits_a_768_px_tablet(page: Page, live_service: LiveService) -> None:
    """Every column of the prescriptions table, the Activate button included, is on screen."""
    user, password = live_service.therapist
    page.set_viewport_size({"width": 768, "height": 1024})
    page.goto(live_service.base_url + "/#/login")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")
    page.click("#pt-new")
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    expect(page.locator("#ed-feas")).to_have_attribute("data-verdict", "exact")
    page.click("#ed-draft")
    expect(page.locator("#ed-save-msg")).to_have_text("Saved as draft.")
    activate = page.locator("#rx-rows [data-activate]")
    expect(activate).to_have_count(1)
    saved = page.locator("table[aria-label=prescriptions] th", has_text="Saved")
    for element in (saved, activate):
        box = element.bounding_box()
        assert box is not None
        assert box["x"] >= 0
        assert box["x"] + box["width"] <= 768, box
    shot(page, "layout-768-patient")
