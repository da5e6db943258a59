"""The session page's heartbeat, from a Worker (the dashboard) against from the main thread (the
design before issue 14), in headless Chromium on a real service with the simulated arm.

For each design and each condition of the page's main thread it prints the heartbeats sent,
the longest gap between two of them (as the browser's network layer reports them) and whether
the session kept its lease:

- ``idle``: the page does nothing special;
- ``busy``: 150 ms chunks of work with 30 ms breaks (a busy page, no task over 200 ms);
- ``frozen``: one task of three lease timeouts (a frozen page: it must lose the lease).

Run: ``.venv/bin/python benchmarks/heartbeat.py [--seconds 15] [--lease-s 5]``. Figures only,
no assertion; the load of the machine shows in the gaps, so compare designs within one run.
"""

from __future__ import annotations

import argparse
import itertools
import json
import re
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from playwright.sync_api import Page, Route, sync_playwright

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tests.frontend.conftest import CHROMIUM, CHROMIUM_ARGS, THERAPIST, LiveService  # noqa: E402 - after the path
from tests.frontend.test_session_page import _new_session, _run, _session_json, _stand_in_viewer  # noqa: E402 - after the path
from tests.live_service import running_service  # noqa: E402 - after the path

# The design before issue 14: a main-thread setInterval that renews the lease every second.
MAIN_THREAD_HEARTBEAT = """id => { window.__hb = setInterval(() => fetch(
  `/api/sessions/${id}/heartbeat`, { method: "POST", credentials: "same-origin" }), 1000); }"""
IDLE_WORKER = "onmessage = () => {};"
BUSY = """ms => { const end = performance.now() + ms;
  const chunk = () => { const t = performance.now(); while (performance.now() - t < 150) {}
    if (performance.now() < end) setTimeout(chunk, 30); };
  chunk(); }"""
FREEZE = "ms => { const t = performance.now(); while (performance.now() - t < ms) {} }"


def _one(page: Page, live: LiveService, design: str, condition: str, args: Any) -> dict[str, Any]:
    _stand_in_viewer(page)
    if design == "main-thread":

        def idle_worker(route: Route) -> None:
            route.fulfill(status=200, content_type="text/javascript", body=IDLE_WORKER)

        page.route(re.compile(r".*/heartbeat-worker\.js$"), idle_worker)
    session_id = _new_session(page, live)
    _run(page)
    if design == "main-thread":
        page.evaluate(MAIN_THREAD_HEARTBEAT, session_id)
    beats: list[float] = []
    page.on(
        "request",
        lambda r: beats.append(time.monotonic()) if r.url.endswith("/heartbeat") else None,
    )
    t0 = time.monotonic()
    if condition == "busy":
        page.evaluate(BUSY, args.seconds * 1000)
    elif condition == "frozen":
        page.evaluate(FREEZE, 3 * args.lease_s * 1000)
    while time.monotonic() - t0 < args.seconds:
        page.wait_for_timeout(250)
    s = _session_json(page, session_id)
    if s["state"] == "running":
        page.click("[data-action=end]")
        page.wait_for_function("() => document.getElementById('ss-state').textContent === 'ended'")
    stamps = [t0, *beats, time.monotonic()] if condition != "frozen" else [t0, *beats]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    return {
        "design": design,
        "condition": condition,
        "heartbeats": len(beats),
        "max_gap_s": round(max(gaps), 3) if gaps else None,
        "state": s["state"],
        "kept_lease": bool(s["holds_robot"]),
        "abort_reason": s["abort_reason"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=15.0, help="observation per condition")
    ap.add_argument("--lease-s", type=float, default=5.0, help="REHAB_LEASE_TIMEOUT_S")
    args = ap.parse_args()
    env = {"REHAB_LEASE_TIMEOUT_S": str(args.lease_s), "REHAB_VIEWER": "false"}
    rows = []
    with (
        tempfile.TemporaryDirectory() as d,
        running_service(Path(d), users=[(*THERAPIST, "therapist")], env=env) as base,
        sync_playwright() as p,
    ):
        live = LiveService(base_url=base, therapist=THERAPIST)
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        for design in ("worker", "main-thread"):
            for condition in ("idle", "busy", "frozen"):
                context = browser.new_context(viewport={"width": 1280, "height": 900})
                page = context.new_page()
                page.set_default_timeout(120_000)
                row = _one(page, live, design, condition, args)
                context.close()
                rows.append(row)
                print(json.dumps(row), flush=True)
        browser.close()


if __name__ == "__main__":
    main()
