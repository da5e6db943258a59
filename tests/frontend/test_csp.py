"""The Content-Security-Policy in a real browser (issue 15, finding 6): an injected inline
script does not run on the dashboard; the dashboard and the offline API docs still work."""

from __future__ import annotations

import contextlib

from playwright.sync_api import Error as PlaywrightError
from playwright.sync_api import sync_playwright

from tests.frontend.conftest import CHROMIUM_ARGS, LiveService, browser_page


def test_injected_inline_script_does_not_run(chromium_path: str, live_service: LiveService) -> None:
    with browser_page(chromium_path, "csp") as page:
        violations: list[str] = []
        page.on(
            "console",
            lambda m: violations.append(m.text) if "Content Security Policy" in m.text else None,
        )
        page.goto(live_service.base_url + "/")
        page.wait_for_selector("input[type=password]")  # the dashboard's module script ran
        assert violations == [], violations
        page.evaluate(
            "() => { window.__violations = [];"
            " document.addEventListener('securitypolicyviolation',"
            " e => window.__violations.push(e.violatedDirective)); }"
        )
        with contextlib.suppress(PlaywrightError):  # Playwright reports the blocked script
            page.add_script_tag(content="window.__injected = 1;")
        page.evaluate(
            "() => { const s = document.createElement('script');"
            " s.textContent = 'window.__injected2 = 1'; document.body.appendChild(s); }"
        )
        page.evaluate(
            "() => document.body.insertAdjacentHTML('beforeend',"
            " '<img src=x onerror=\"window.__injected3 = 1\">')"
        )
        # Each of the three was refused by the policy (a condition, not a sleep):
        page.wait_for_function("() => window.__violations.length >= 3")
        injected = page.evaluate(
            "() => [window.__injected, window.__injected2, window.__injected3]"
        )
        assert injected == [None, None, None]
        assert any("Content Security Policy" in v for v in violations)


def test_offline_docs_start_under_the_csp(chromium_path: str, live_service: LiveService) -> None:
    # Its own browser: the docs' stylesheet names a web font that cannot load offline, and
    # browser_page's closing screenshot would wait for it.
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        try:
            page = browser.new_page()
            violations: list[str] = []
            page.on(
                "console",
                lambda m: (
                    violations.append(m.text) if "Content Security Policy" in m.text else None
                ),
            )
            page.goto(live_service.base_url + "/docs")
            # Rendered by Swagger UI, which the page's inline start-up script starts:
            page.wait_for_selector(".swagger-ui .information-container", timeout=30_000)
            assert violations == [], violations
        finally:
            browser.close()
