"""Does the session page stall while the 3D view is in sight? (layer: benchmarks; loopback only,
bounded; prints figures, asserts nothing).

Starts the service on the simulated arm (``python -m backend``'s own start-up, 127.0.0.1, a free
port, the production lease timeout), drives Debian's headless Chromium (``--disable-gpu``:
software WebGL, as on the clinic's thin clients and this machine) through Playwright: log in as
a therapist, open a session, calibrate (the page takes the robot's lease and heartbeats it),
arm, start, run a path-tracing exercise performed by the virtual patient (restarted whenever it
finishes), then for ``--seconds`` keep the session page's 3D view panel in sight, scrolling away
and back every few seconds. Reported:

- the longest main-thread task (``PerformanceObserver('longtask')``) seen in the session page
  and in the 3D view's frame (same origin, same main thread), and how many were over 200 ms;
- the longest gap between the page's 50 ms interval ticks (a stall the observer cannot miss);
- the heartbeats the **service** received (the service process records when each renewal is
  accepted): their count and the longest gap between two of them;
- whether the session was aborted (and why), from the service;
- the live stream's rate on the page's main thread (messages per second) and its longest gap;
- which view the page chose (the 3D view, or the 2D view with the reason).

Run: ``.venv/bin/python benchmarks/page_stall.py [--seconds 300] [--view auto|3d]``
(``--view 3d`` presses the page's "Show the 3D view here anyway": the in-page 3D view under
software WebGL, for the figures before the fix).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
VIEWPORT = {"width": 1366, "height": 850}
ADMIN_PASSWORD = "page-stall-admin-password"
THERAPIST = ("stall-therapist", "stall-therapist-password-1")
PRESCRIPTION: dict[str, Any] = {
    "q_rad": [0.5235987755982988, 0.5235987755982988],
    "kx_n_per_m": 1500.0,
    "ky_n_per_m": 1500.0,
    "displacement_m": [0.03, 0.0],
    "method": "hybrid",
    "activate": True,
}
SCROLL_PERIOD_S = 6.0  # away from the 3D view and back, once per period
LONG_TASK_MS = 200.0

# Runs in every frame (the session page and the 3D view's iframe) before its own scripts.
PROBE_JS = """
(() => {
  const s = { longest_ms: 0, n_long: 0, n_over: 0, tick_gap_ms: 0, ws_msgs: 0, ws_gap_ms: 0,
              t0: performance.now() };
  window.__stall = s;
  window.__stallReset = () => {
    Object.assign(s, { longest_ms: 0, n_long: 0, n_over: 0, tick_gap_ms: 0, ws_msgs: 0,
                       ws_gap_ms: 0, t0: performance.now() });
  };
  try {
    new PerformanceObserver((list) => {
      for (const e of list.getEntries()) {
        if (e.startTime < s.t0) continue;
        s.n_long += 1;
        if (e.duration > LIMIT_MS) s.n_over += 1;
        s.longest_ms = Math.max(s.longest_ms, e.duration);
      }
    }).observe({ type: "longtask", buffered: true });
  } catch (err) { s.observer_error = String(err); }
  let last = performance.now();
  setInterval(() => {
    const now = performance.now();
    if (last >= s.t0) s.tick_gap_ms = Math.max(s.tick_gap_ms, now - last);
    last = now;
  }, 50);
  const WS = window.WebSocket;
  window.WebSocket = class extends WS {
    constructor(...args) {
      super(...args);
      if (!String(args[0]).includes("/live")) return;
      let prev = 0;
      this.addEventListener("message", () => {
        const now = performance.now();
        if (prev >= s.t0) s.ws_gap_ms = Math.max(s.ws_gap_ms, now - prev);
        prev = now;
        s.ws_msgs += 1;
      });
    }
  };
})();
""".replace("LIMIT_MS", f"{LONG_TASK_MS:.0f}")


@dataclass(frozen=True)
class FrameFigures:
    longest_task_ms: float
    long_tasks: int
    over_limit: int
    tick_gap_ms: float
    ws_messages: int
    ws_gap_ms: float
    window_s: float


# -- the service (a child process: python -m backend, heartbeats recorded) ---------------------
def serve(heartbeat_log: str) -> None:
    """``python -m backend`` with one addition: each accepted lease renewal's monotonic time is
    appended to ``heartbeat_log`` (the service's view of the page's heartbeat)."""
    from backend.__main__ import main
    from backend.app.sessions.machine import SessionMachine

    log = open(heartbeat_log, "a", buffering=1, encoding="utf-8")  # noqa: SIM115 - process-long
    renew = SessionMachine.heartbeat

    def heartbeat(self: SessionMachine, session_id: Any, *, holder: str) -> float:
        out = renew(self, session_id, holder=holder)
        log.write(f"{time.monotonic():.6f}\n")
        return out

    SessionMachine.heartbeat = heartbeat  # type: ignore[method-assign]
    main([])


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start_service(data: Path, heartbeat_log: Path) -> tuple[subprocess.Popen[bytes], str]:
    port = _free_port()
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "REHAB_PORT": str(port),
        "REHAB_GATE_PORT": str(_free_port()),
        "REHAB_DATA_DIR": str(data),
        "REHAB_ADMIN_PASSWORD": ADMIN_PASSWORD,
        # What is measured is the page: a control-loop deadline missed on this shared machine
        # must not fault the simulated arm. The lease timeout stays the production one (5 s).
        "REHAB_SIM_TOLERATE_STALLS": "true",
        "REHAB_ARGON2_MEMORY_KIB": "8192",
        "REHAB_ARGON2_TIME_COST": "1",
    }
    log = open(data / "service.log", "wb")  # noqa: SIM115 - closed with the process
    proc = subprocess.Popen(
        [sys.executable, __file__, "--serve", str(heartbeat_log)],
        env=env,
        cwd=ROOT,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 120.0
    while True:
        try:
            if httpx.get(f"{url}/api/health", timeout=2, trust_env=False).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError(f"the service did not start:\n{(data / 'service.log').read_text()}")
        time.sleep(0.2)


def _setup(url: str) -> tuple[httpx.Client, str]:
    """A therapist, a patient, the hybrid prescription and a new session: (client, session id)."""
    c = httpx.Client(base_url=f"{url}/api", timeout=30, trust_env=False)
    r = c.post("/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    r.raise_for_status()
    admin = {"Authorization": f"Bearer {r.json()['access_token']}"}
    user, password = THERAPIST
    c.post(
        "/users", json={"username": user, "password": password, "role": "therapist"}, headers=admin
    ).raise_for_status()
    r = c.post("/auth/token", data={"username": user, "password": password})
    r.raise_for_status()
    c.cookies.clear()
    c.headers["Authorization"] = f"Bearer {r.json()['access_token']}"
    pid = c.post("/patients", json={"affected_side": "left"}).json()["id"]
    rx = c.post(f"/patients/{pid}/prescriptions", json=PRESCRIPTION).json()
    r = c.post(f"/patients/{pid}/sessions", json={"prescription_id": rx["id"]})
    r.raise_for_status()
    return c, str(r.json()["id"])


# -- the browser ---------------------------------------------------------------------------------
def _figures(frame: Any) -> FrameFigures | None:
    try:
        raw = frame.evaluate(
            "() => window.__stall ? {...window.__stall, now: performance.now()} : null"
        )
    except Exception:  # noqa: BLE001 - a frame that went away has no figures
        return None
    if raw is None:
        return None
    return FrameFigures(
        longest_task_ms=float(raw["longest_ms"]),
        long_tasks=int(raw["n_long"]),
        over_limit=int(raw["n_over"]),
        tick_gap_ms=float(raw["tick_gap_ms"]),
        ws_messages=int(raw["ws_msgs"]),
        ws_gap_ms=float(raw["ws_gap_ms"]),
        window_s=(float(raw["now"]) - float(raw["t0"])) / 1e3,
    )


def _click_when_enabled(page: Any, selector: str, timeout_ms: float = 180_000) -> None:
    page.locator(selector).wait_for(state="visible", timeout=timeout_ms)
    page.wait_for_function(
        "(s) => { const b = document.querySelector(s); return b && !b.disabled; }",
        arg=selector,
        timeout=timeout_ms,
    )
    page.click(selector)


def _run_session(page: Any, url: str, sid: str) -> None:
    user, password = THERAPIST
    page.goto(url + "/")
    page.fill("#login-user", user)
    page.fill("#login-pass", password)
    page.click("#login-go")
    page.locator("h1", has_text="Patients").wait_for(timeout=60_000)
    page.goto(f"{url}/#/sessions/{sid}")
    for action, state in (("calibrate", "calibrated"), ("arm", "armed"), ("start", "running")):
        if action == "arm" and page.locator("[data-ack]").count():
            page.click("[data-ack]")  # an alarm latched by an earlier run
            page.locator(".alarm").first.wait_for(state="detached", timeout=60_000)
        for attempt in range(10):  # the control process may still be starting: 409, retried
            _click_when_enabled(page, f"[data-action={action}]")
            page.wait_for_function(
                "(s) => document.querySelector('#ss-state')?.textContent === s"
                " || document.querySelector('#ss-msg')?.className === 'error-text'",
                arg=state,
                timeout=180_000,
            )
            if page.locator("#ss-state").inner_text() == state:
                break
            print(f"{action}: {page.locator('#ss-msg').inner_text()} (retrying)", file=sys.stderr)
            page.wait_for_timeout(2000 * (attempt + 1))
        else:
            raise RuntimeError(f"{action} failed: {page.locator('#ss-msg').inner_text()}")


def _start_exercise(page: Any) -> None:
    page.select_option("#ex-kind", "trace")
    page.select_option("#ex-mode", "passive")
    page.select_option("#ex-path", "circle")
    page.fill("#ex-size", "5")
    page.fill("#ex-speed", "5")
    page.fill("#ex-laps", "50")
    _click_when_enabled(page, "#ex-start")


def _view_in_sight(page: Any) -> str:
    """Scroll the 3D view's panel into sight; returns which view the page shows."""
    page.evaluate("() => document.querySelector('#ss-viewer-panel')?.scrollIntoView()")
    return str(
        page.evaluate(
            """() => {
              const p = document.querySelector('#ss-viewer-panel');
              if (!p || p.hidden) return 'none (the 3D view is off)';
              return p.dataset.view === '2d'
                ? `2D view (${p.dataset.reason || 'no reason given'})` : '3D view';
            }"""
        )
    )


def _service_state(api: httpx.Client, sid: str) -> tuple[str, str]:
    s = api.get(f"/sessions/{sid}").json()
    return str(s["state"]), str(s.get("abort_reason") or "")


def _heartbeat_gaps(path: Path, t0: float, t1: float) -> tuple[int, float]:
    times = [float(x) for x in path.read_text().split() if t0 <= float(x) <= t1]
    edges = [t0, *times, t1]
    return len(times), max(b - a for a, b in itertools.pairwise(edges))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=300.0, help="measured window (s)")
    parser.add_argument(
        "--view",
        choices=("auto", "3d", "window"),
        default="auto",
        help=(
            "auto: the page's own choice; 3d: ask for the in-page 3D view anyway; window: "
            "open the 3D view in its own window beside the session page"
        ),
    )
    parser.add_argument("--serve", metavar="HEARTBEAT_LOG", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.serve:
        serve(args.serve)
        return
    from playwright.sync_api import sync_playwright

    seconds = min(max(args.seconds, 10.0), 1800.0)
    data = Path(tempfile.mkdtemp(prefix="rehab-page-stall-"))
    heartbeat_log = data / "heartbeats.txt"
    heartbeat_log.touch()
    proc, url = _start_service(data, heartbeat_log)
    try:
        api, sid = _setup(url)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            context = browser.new_context(viewport=VIEWPORT)  # type: ignore[arg-type]
            context.add_init_script(PROBE_JS)
            page = context.new_page()
            page.set_default_timeout(180_000)
            _run_session(page, url, sid)
            _start_exercise(page)
            renderer = page.evaluate(
                """() => { const gl = document.createElement('canvas').getContext('webgl');
                  const x = gl && gl.getExtension('WEBGL_debug_renderer_info');
                  return x ? gl.getParameter(x.UNMASKED_RENDERER_WEBGL) : 'unknown'; }"""
            )
            page.locator("#ss-viewer-panel").wait_for(state="attached")
            popup = None
            if args.view == "3d":
                page.click("#ss-viewer-3d-anyway", timeout=60_000)
            elif args.view == "window":
                with context.expect_page(timeout=60_000) as opened:
                    page.click("#ss-viewer-3d-window", timeout=60_000)
                popup = opened.value  # the 3D view renders there, in its own process
                popup.wait_for_load_state("domcontentloaded", timeout=180_000)
            print(
                f"session page with the 3D view panel in sight, {seconds:.0f} s, headless "
                f"Chromium --disable-gpu (WebGL renderer: {renderer}), {os.cpu_count()} CPUs, "
                f"viewport {VIEWPORT['width']}x{VIEWPORT['height']}"
            )
            for frame in page.frames:
                frame.evaluate("() => window.__stallReset && window.__stallReset()")
            t0 = time.monotonic()
            view = _view_in_sight(page)
            exercises, t_next = 1, t0 + SCROLL_PERIOD_S
            while (now := time.monotonic()) < t0 + seconds:
                if now >= t_next:
                    page.evaluate("() => window.scrollTo(0, 0)")
                    page.wait_for_timeout(1000)
                    view = _view_in_sight(page)
                    t_next = now + SCROLL_PERIOD_S
                    if page.locator("#ex-start").is_enabled():  # the exercise finished
                        page.click("#ex-start")
                        exercises += 1
                page.wait_for_timeout(500)
            t1 = time.monotonic()
            figures = {f.url: _figures(f) for f in page.frames}
            state_on_page = page.locator("#ss-state").inner_text()
            if popup is not None:
                drawn = popup.get_by_text("E-STOP — stop the arm").first.is_visible()
                print(f"the 3D view's own window: {popup.url} (its E-STOP drawn: {drawn})")
            browser.close()
        state, reason = _service_state(api, sid)
        n_hb, hb_gap_s = _heartbeat_gaps(heartbeat_log, t0, t1)
        _report(view, figures, n_hb, hb_gap_s, state, reason, state_on_page, exercises, t1 - t0)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()


def _report(
    view: str,
    figures: dict[str, FrameFigures | None],
    n_heartbeats: int,
    heartbeat_gap_s: float,
    state: str,
    reason: str,
    state_on_page: str,
    exercises: int,
    window_s: float,
) -> None:
    print(f"view shown: {view}; exercises started: {exercises}; window {window_s:.1f} s")
    print(
        f"{'frame':<28} {'longest task':>13} {'long tasks':>11} {'>200 ms':>8} "
        f"{'tick gap max':>13} {'live msgs/s':>12} {'live gap max':>13}"
    )
    for frame_url, f in figures.items():
        name = frame_url.split("://", 1)[-1].split("/", 1)[-1][:27] or "(page)"
        name = "/" + name if not name.startswith("(") else name
        if f is None:
            print(f"{name:<28} (no figures)")
            continue
        live = (
            f"{f.ws_messages / f.window_s:>12.1f} {f.ws_gap_ms:>10.0f} ms"
            if f.ws_messages
            else f"{'—':>12} {'—':>13}"
        )
        print(
            f"{name:<28} {f.longest_task_ms:>10.0f} ms {f.long_tasks:>11} {f.over_limit:>8} "
            f"{f.tick_gap_ms:>10.0f} ms {live}"
        )
    print(
        f"heartbeats received by the service: {n_heartbeats}, longest gap {heartbeat_gap_s:.2f} s "
        "(lease timeout 5.0 s)"
    )
    aborted = state == "aborted"
    print(
        f"session aborted: {'yes: ' + reason if aborted else 'no'} (service: {state}, "
        f"page: {state_on_page})"
    )
    print(
        json.dumps(
            {
                "longest_task_ms": max(
                    (f.longest_task_ms for f in figures.values() if f), default=0.0
                ),
                "heartbeat_gap_max_s": round(heartbeat_gap_s, 3),
                "aborted": aborted,
            }
        )
    )


if __name__ == "__main__":
    main()
