"""Accounts in the dashboard, in headless Chromium, against a real service started without an
admin password (the first start prints one): the printed password must be changed at the
first log-in, then the administrator's home is user management (create, reset a password,
deactivate, a user's API tokens and their revocation), and a therapist changes their own
password. Screenshots go to artifacts/dashboard/ and /tmp/clinic-shots/."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, Page, expect, sync_playwright

from tests.frontend.conftest import ARTIFACTS, CHROMIUM_ARGS
from tests.live_service import running_service

pytestmark = pytest.mark.timeout(600)
expect.set_options(timeout=60_000)

SHOTS = Path("/tmp/clinic-shots")
ADMIN_NEW = "the-admins-own-password"
THERAPIST_TEMP = "temporary-password-1"
THERAPIST_OWN = "the-therapists-password"
THERAPIST_OWN_2 = "the-therapists-second-password"


def _shot(page: Page, name: str) -> None:
    for folder in (ARTIFACTS, SHOTS):
        folder.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(folder / f"{name}.png"), full_page=True)


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str]]:
    """A fresh service whose admin password was printed at the first start: (url, password)."""
    data = tmp_path_factory.mktemp("accounts-service")
    with running_service(data, admin_password=None, start_timeout_s=300) as url:
        log = (data / "service.log").read_text()
        m = re.search(r"with password\s+(\S+)\s", log)
        assert m is not None, log
        yield url, m.group(1)


@pytest.fixture
def browser(chromium_path: str) -> Iterator[Browser]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=chromium_path, args=CHROMIUM_ARGS)
        yield b
        b.close()


def _page(browser: Browser, errors: list[str]) -> Page:
    pg = browser.new_context(viewport={"width": 1280, "height": 900}).new_page()
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.set_default_timeout(60_000)
    return pg


def _login(page: Page, base: str, user: str, password: str) -> None:
    page.goto(f"{base}/#/login")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")


def _change_password(page: Page, current: str, new: str) -> None:
    page.fill("#pw-current", current)
    page.fill("#pw-new", new)
    page.fill("#pw-repeat", new)
    page.click("#pw-go")


def test_accounts_from_the_first_start_on(browser: Browser, service: tuple[str, str]) -> None:
    base, printed = service
    errors: list[str] = []
    admin = _page(browser, errors)

    # First log-in with the printed password: only the password form, no navigation.
    _login(admin, base, "admin", printed)
    expect(admin.locator("#pw-forced")).to_contain_text("given to you by someone else")
    expect(admin.locator("#nav a")).to_have_count(0)
    # The service refuses everything else meanwhile, with a clear reason.
    refused = admin.request.get(f"{base}/api/users")
    assert refused.status == 403
    assert refused.json()["detail"].startswith("Choose a new password first")
    admin.fill("#pw-current", printed)
    admin.fill("#pw-new", ADMIN_NEW)
    admin.fill("#pw-repeat", ADMIN_NEW + "x")
    admin.click("#pw-go")
    expect(admin.locator("#pw-msg")).to_have_text("The two new passwords differ.")
    _shot(admin, "accounts-1-first-login")
    _change_password(admin, "not-the-printed-one", ADMIN_NEW)
    expect(admin.locator("#pw-msg")).to_have_text("The current password is wrong.")
    _change_password(admin, printed, ADMIN_NEW)

    # The administrator's home is the user list, not Patients.
    expect(admin.locator("h1")).to_have_text("Users")
    expect(admin).to_have_url(re.compile(r"#/users$"))
    expect(admin.locator("#nav a").first).to_have_text("Users")
    expect(admin.locator("body")).not_to_contain_text("may not do this")
    expect(admin.locator("#us-rows tr[data-name=admin]")).to_contain_text("(you)")

    # Create a therapist (temporary password) and a researcher.
    admin.fill("#nu-name", "t.anna")
    admin.fill("#nu-pass", "short")
    admin.click("#nu-go")
    expect(admin.locator("#nu-msg")).to_contain_text("at least 12 characters")
    admin.fill("#nu-pass", THERAPIST_TEMP)
    admin.click("#nu-go")
    expect(admin.locator("#nu-msg")).to_have_text("Account t.anna created (therapist).")
    anna = admin.locator("#us-rows tr[data-name='t.anna']")
    expect(anna).to_contain_text("must choose a new password")
    admin.fill("#nu-name", "r.ben")
    admin.select_option("#nu-role", "researcher")
    admin.fill("#nu-pass", "researcher-password")
    admin.uncheck("#nu-force")
    admin.click("#nu-go")
    ben = admin.locator("#us-rows tr[data-name='r.ben']")
    expect(ben).to_contain_text("researcher")
    expect(ben).not_to_contain_text("must choose")
    admin.fill("#nu-name", "T.ANNA")
    admin.fill("#nu-pass", THERAPIST_TEMP)
    admin.click("#nu-go")
    expect(admin.locator("#nu-msg")).to_contain_text("That user name is taken")
    expect(admin.locator("#au-list")).to_contain_text("created an account: t.anna")

    # The therapist's first log-in: their own password, then Patients; later a voluntary change.
    ther = _page(browser, errors)
    _login(ther, base, "t.anna", THERAPIST_TEMP)
    expect(ther.locator("#pw-forced")).to_be_visible()
    _change_password(ther, THERAPIST_TEMP, THERAPIST_OWN)
    expect(ther.locator("h1")).to_have_text("Patients")
    expect(ther.locator("body")).not_to_contain_text("may not do this")
    expect(ther.locator("#pt-rows")).not_to_contain_text("Loading")  # its request is done
    ther.click("#my-password")
    expect(ther.locator("h1")).to_have_text("Change my password")
    expect(ther.locator("#pw-forced")).to_have_count(0)
    _change_password(ther, THERAPIST_OWN, THERAPIST_OWN_2)
    expect(ther.locator("#pw-msg")).to_contain_text("Your password has been changed")
    _shot(ther, "accounts-2-own-password")

    # A script of the therapist's holds two API tokens.
    with httpx.Client(base_url=f"{base}/api", timeout=30) as c:
        r = c.post("/auth/token", data={"username": "t.anna", "password": THERAPIST_OWN_2})
        r.raise_for_status()
        auth = {"Authorization": f"Bearer {r.json()['access_token']}"}
        tokens = [
            c.post("/auth/api-tokens", json={"name": n, "scopes": s}, headers=auth).json()
            for n, s in (("analysis notebook", ["read"]), ("nightly export", ["read", "write"]))
        ]

    # The admin sees them and revokes one.
    admin.reload()
    anna = admin.locator("#us-rows tr[data-name='t.anna']")
    expect(anna).not_to_contain_text("must choose")
    anna.locator("[data-act=tokens]").click()
    detail = admin.locator("#us-rows tr.detail:not([hidden])")
    expect(detail.locator("tr[data-token]")).to_have_count(2)
    expect(detail).to_contain_text("analysis notebook")
    expect(detail).to_contain_text("read, change data")
    _shot(admin, "accounts-3-users-tokens")
    detail.locator(f"tr[data-token='{tokens[0]['id']}'] button[data-revoke]").click()
    expect(detail.locator(f"tr[data-token='{tokens[0]['id']}']")).to_contain_text("revoked")
    expect(detail.locator(".tok-msg")).to_contain_text("stops working at once")
    with httpx.Client(base_url=f"{base}/api", timeout=30) as c:
        me = c.get("/auth/me", headers={"Authorization": f"Bearer {tokens[0]['token']}"})
        assert me.status_code == 401
        me = c.get("/auth/me", headers={"Authorization": f"Bearer {tokens[1]['token']}"})
        assert me.status_code == 200

    # Reset the researcher's password; deactivate the therapist.
    ben.locator("[data-act=reset]").click()
    admin.fill("#us-rows tr.detail:not([hidden]) .reset-pass", "researcher-temp-pass")
    admin.locator("#us-rows tr.detail:not([hidden]) button[type=submit]").click()
    expect(admin.locator("#us-msg")).to_contain_text("The password of r.ben has been reset")
    expect(ben).to_contain_text("must choose a new password")
    anna.locator("[data-act=deactivate]").click()
    expect(admin.locator("#us-msg")).to_contain_text("t.anna is deactivated")
    expect(anna).to_contain_text("deactivated")
    expect(anna.locator("[data-act=activate]")).to_have_text("Reactivate")
    expect(admin.locator("#au-list")).to_contain_text("revoked an API token")
    expect(admin.locator("#au-list")).to_contain_text("changed an account: t.anna")
    expect(admin.locator("#au-list")).to_contain_text("changed their own password")
    _shot(admin, "accounts-4-users")

    # The deactivated therapist's open page is sent to the log-in at its next request.
    ther.goto(f"{base}/#/patients")
    expect(ther.locator("#login-form")).to_be_visible()
    assert errors == [], errors
