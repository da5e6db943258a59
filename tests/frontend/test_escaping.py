"""Hostile text from the service renders as text and never runs, in headless Chromium against
a real service on the simulated arm.

A patient's notes are stored and served by the real service. The mapper's violations and
errors and the session's events are the service's words; the page must not trust them either,
so the test rewrites those real responses on their way to the page (Playwright's routing) with
markup payloads, including ones that try to break out of an attribute. Each payload would set
``window.__xss`` or add an element if it were parsed as markup."""

from __future__ import annotations

import json
from collections.abc import Iterator
from typing import Any

import pytest
from playwright.sync_api import Page, Route, expect

from tests.frontend.conftest import LiveService, browser_page, shot

expect.set_options(timeout=30_000)

PAYLOAD = "<img src=x onerror=__xss=1><script>__xss=2</script>&amp;"
ATTR_PAYLOAD = "\"'><img src=x onerror=__xss=3>"


@pytest.fixture
def page(chromium_path: str) -> Iterator[Page]:
    with browser_page(chromium_path, "last-escaping") as pg:
        yield pg


def _login(page: Page, live: LiveService) -> None:
    user, password = live.therapist
    page.goto(live.base_url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    expect(page.locator("h1")).to_have_text("Patients")


def _api(page: Page, method: str, path: str, body: object = None) -> Any:
    """Call the service the way the page does (its own api.js, its cookie)."""
    return page.evaluate(
        """async ([method, path, body]) => {
            const { api } = await import("/app/js/api.js");
            return api(method, path, body === null ? undefined : body);
        }""",
        [method, path, body],
    )


def _assert_nothing_ran(page: Page) -> None:
    # A payload parsed as markup would leave its element in the page; none may exist.
    assert page.locator("#view img, #view script, #nav img, #who img").count() == 0
    assert page.evaluate("() => window.__xss") is None


def test_html_helper_escapes_by_default(page: Page, live_service: LiveService) -> None:
    _login(page, live_service)
    got = page.evaluate(
        """async () => {
            const { html, setHtml, setHtmlIfChanged, escapeHtml } = await import("/app/js/html.js");
            const refused = (value) => {
                try { setHtml(document.createElement("div"), value); return false; }
                catch (err) { return err instanceof TypeError; }
            };
            const real = html`<b>x</b>`;
            const box = document.createElement("div");
            const first = setHtmlIfChanged(box, html`<i>${"a"}</i>`);
            const button = box.firstChild;
            const again = setHtmlIfChanged(box, html`<i>${"a"}</i>`);
            const kept = box.firstChild === button;
            const changed = setHtmlIfChanged(box, html`<i>${"b"}</i>`);
            return {
                ifChanged: [first, again, kept, changed, box.innerHTML],
                text: String(html`<p title="${'"x'}">${"<b>&'"}</p>`),
                nested: String(html`<ul>${["a<", html`<li>b</li>`, null]}</ul>`),
                nothing: String(html`${null}${undefined}${false}${0}`),
                escape: escapeHtml("<a href='x'>&</a>"),
                string: refused("<b>x</b>"),
                forged: refused(Object.create(Object.getPrototypeOf(real))),
                lookalike: refused({ toString: () => "<b>x</b>" }),
            };
        }"""
    )
    assert got == {
        "ifChanged": [True, False, True, True, "<i>b</i>"],
        "text": '<p title="&quot;x">&lt;b&gt;&amp;&#39;</p>',
        "nested": "<ul>a&lt;<li>b</li></ul>",
        "nothing": "0",
        "escape": "&lt;a href=&#39;x&#39;&gt;&amp;&lt;/a&gt;",
        "string": True,
        "forged": True,
        "lookalike": True,
    }


def test_patient_notes_render_as_text(page: Page, live_service: LiveService) -> None:
    _login(page, live_service)
    page.click("#pt-new")
    page.fill("#new-notes", PAYLOAD)
    page.click("#pt-save")
    expect(page.locator("h1")).to_contain_text("Patient P-")
    # the patient's page: the notes as text, and the edit form's field holds them unchanged
    expect(page.locator("dl.kv dd").nth(3)).to_have_text(PAYLOAD)
    page.click("summary")
    expect(page.locator("#ed-notes")).to_have_value(PAYLOAD)
    _assert_nothing_ran(page)
    # the list and its search
    page.click("nav >> text=Patients")
    page.fill("#pt-search", "onerror")
    row = page.locator("#pt-rows tr[data-id]")
    expect(row).to_have_count(1)
    expect(row.locator("td").nth(3)).to_have_text(PAYLOAD)
    _assert_nothing_ran(page)
    shot(page, "12-escaped-notes")


def test_mapper_words_render_as_text(page: Page, live_service: LiveService) -> None:
    """The two sites that once wrote the service's words unescaped: a violation's message
    (and its limit, in an attribute) and the mapper's error."""
    _login(page, live_service)

    def hostile_violation(route: Route) -> None:
        response = route.fetch()
        body = response.json()
        body["feasible"] = False
        body["violations"] = [
            {
                "limit": ATTR_PAYLOAD,
                "message": PAYLOAD,
                "value": 1.0,
                "bound": 2.0,
                "unit": "<b>N</b>",
            }
        ]
        route.fulfill(response=response, body=json.dumps(body))

    page.route("**/api/stiffness/map", hostile_violation)
    page.click("nav >> text=Calculator")
    violation = page.locator(".violations li")
    expect(violation).to_have_count(1)
    expect(violation).to_contain_text(PAYLOAD)
    # the limit's name is no longer in the words (a sentence for therapists) but in an
    # attribute, where it stays text too
    expect(violation).to_have_attribute("data-limit", ATTR_PAYLOAD)
    assert violation.get_attribute("data-limit") == ATTR_PAYLOAD
    _assert_nothing_ran(page)

    page.unroute("**/api/stiffness/map")
    page.route(
        "**/api/stiffness/map",
        lambda route: route.fulfill(
            status=422, content_type="application/json", body=json.dumps({"detail": PAYLOAD})
        ),
    )
    page.fill("#ed-kx", "1400")
    expect(page.locator("[data-testid=mapper-error]")).to_have_text(PAYLOAD + ".")  # a sentence
    _assert_nothing_ran(page)
    shot(page, "13-escaped-mapper-error")


def test_session_events_render_as_text(page: Page, live_service: LiveService) -> None:
    _login(page, live_service)
    patient = _api(
        page, "POST", "/api/patients", {"affected_side": "left", "notes": PAYLOAD, "caps": {}}
    )
    rx = _api(
        page,
        "POST",
        f"/api/patients/{patient['id']}/prescriptions",
        {
            "q_rad": [0.5235987755982988, 0.5235987755982988],
            "kx_n_per_m": 800.0,
            "ky_n_per_m": 800.0,
            "displacement_m": [0.0, 0.02],
            "method": "hybrid",
            "activate": True,
        },
    )
    session = _api(
        page, "POST", f"/api/patients/{patient['id']}/sessions", {"prescription_id": rx["id"]}
    )

    def hostile_events(route: Route) -> None:
        response = route.fetch()
        events = response.json()
        events.append({"kind": ATTR_PAYLOAD, "message": PAYLOAD, "at": "2026-01-01T12:00:00Z"})
        route.fulfill(response=response, body=json.dumps(events))

    page.route("**/api/sessions/*/events", hostile_events)
    try:
        page.evaluate(f"location.hash = '#/sessions/{session['id']}'")
        hostile = page.locator("#ss-events li").first
        expect(hostile).to_contain_text(PAYLOAD)
        expect(hostile.locator(".badge")).to_have_text(ATTR_PAYLOAD)
        assert hostile.get_attribute("data-kind") == ATTR_PAYLOAD
        _assert_nothing_ran(page)
        shot(page, "14-escaped-events")
    finally:
        _api(page, "POST", f"/api/sessions/{session['id']}/end")
