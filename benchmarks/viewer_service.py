"""Benchmark of the 3D view in the real service: does watching the arm cost the control loop?
(layer: benchmarks; loopback only, bounded).

Starts the service (uvicorn, the simulated control process spawned as in production, the 3D
view on), runs a session (armed, running the hybrid prescription), then for 0, 1 and 10
connected wire-level viewers (:mod:`tests.backend.viewer.wire`, through the authenticating proxy),
while the view's simulated hand moves the endpoint on a slow circle,
measures over a window: the control loop's missed-deadline share ((overruns + skipped
deadlines) / deadlines, from the control process's own counters), its period-error p99 and
CPU share, the scene update rate each viewer receives (endpoint updates per second) and the
service process's CPU share (uvicorn + proxy + viser + render thread + this script's clients).

Run: ``.venv/bin/python benchmarks/viewer_service.py [--seconds 20] [--rate 500]``. The
viewers run in this process and share its GIL with the service; the control loop is its own
process, so what it feels is CPU contention only.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import secrets
import socket
import statistics
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import uvicorn

from backend.app.main import create_app
from backend.app.settings import RobotMode, Settings
from hardware.arm import forward_kinematics
from tests.backend.viewer.wire import FakeViewer, Message

_PASSWORD = "benchmark-password-1"
_PRESCRIPTION: dict[str, Any] = {
    "q_rad": [0.5235987755982988, 0.5235987755982988],
    "kx_n_per_m": 1500.0,
    "ky_n_per_m": 1500.0,
    "displacement_m": [0.03, 0.0],
    "method": "hybrid",
    "activate": True,
}


@dataclass(frozen=True)
class Row:
    viewers: int
    missed_share: float
    period_error_p99_ms: float
    control_cpu_share: float
    rate_min_hz: float
    rate_median_hz: float
    service_cpu_share: float


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def _loop_stats(app: Any) -> Any:
    """The control process's own loop statistics (its latest snapshot)."""
    snapshot = app.state.ctx.robot._client.latest_state()
    return None if snapshot is None else snapshot.stats


def _session(http: httpx.Client) -> tuple[dict[str, str], str, str]:
    """(therapist headers, session id, cookie) of a session running the hybrid prescription."""
    r = http.post("/api/auth/token", data={"username": "admin", "password": _PASSWORD})
    admin = {"Authorization": f"Bearer {r.json()['access_token']}"}
    http.post(
        "/api/users",
        json={"username": "bench", "password": _PASSWORD, "role": "therapist"},
        headers=admin,
    )
    r = http.post("/api/auth/token", data={"username": "bench", "password": _PASSWORD})
    token = r.json()["access_token"]
    http.cookies.clear()
    h = {"Authorization": f"Bearer {token}"}
    pid = http.post("/api/patients", json={"affected_side": "left"}, headers=h).json()["id"]
    rx = http.post(f"/api/patients/{pid}/prescriptions", json=_PRESCRIPTION, headers=h).json()
    sid = http.post(
        f"/api/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h
    ).json()["id"]
    for action in ("calibrate", "recover", "arm", "start"):
        for _ in range(5):
            r = http.post(f"/api/sessions/{sid}/{action}", headers=h)
            if r.status_code == 200:
                break
            time.sleep(0.5)
        if r.status_code != 200:
            raise RuntimeError(f"{action}: {r.text}")
    return h, sid, f"rehab_session={token}"


def _move_the_arm(app: Any, stop: threading.Event) -> None:
    """The simulated patient's hand (the view's own) on a slow 2 cm circle about p0, so that
    every frame carries new positions (an arm at rest sends no scene updates)."""
    ctx = app.state.ctx
    hand = ctx.viewer.hand
    control = ctx.sessions.machine.current  # the benchmark's own session: its lease holder
    geometry = ctx.settings.geometry()
    p0 = forward_kinematics(geometry, np.array(_PRESCRIPTION["q_rad"]))
    t0 = time.monotonic()
    while not stop.wait(0.05):
        w = 2.0 * math.pi * (time.monotonic() - t0) / 4.0
        target = (float(p0[0] + 0.02 * math.cos(w)), float(p0[1] + 0.02 * math.sin(w)))
        hand.set(control.session_id, target, control.holder, force_cap_n=None)


async def _measure(app: Any, port: int, cookie: str, n_viewers: int, seconds: float) -> Row:
    counts = [0] * n_viewers
    fakes: list[FakeViewer] = []

    def counter(i: int) -> Callable[[float, float, list[Message]], None]:
        def on_frame(_t_sent: float, _t_recv: float, messages: list[Message]) -> None:
            for m in messages:
                if m.get("type") == "SetPositionMessage" and m.get("name") == "/arm/endpoint":
                    counts[i] += 1

        return on_frame

    for _ in range(n_viewers):
        fake = FakeViewer(
            f"ws://127.0.0.1:{port}/viewer/view",
            cookie=cookie,
            origin=f"http://127.0.0.1:{port}",
        )
        await fake.__aenter__()
        await fake.send_camera()
        fakes.append(fake)
    await asyncio.sleep(2.0)  # connect, replay the scene, settle
    for i, fake in enumerate(fakes):
        fake.messages.clear()
        fake.on_frame = counter(i)
    s0, cpu0, wall0 = _loop_stats(app), _cpu_s(), time.perf_counter()
    await asyncio.sleep(seconds)
    s1, cpu1, wall1 = _loop_stats(app), _cpu_s(), time.perf_counter()
    wall = wall1 - wall0
    for fake in fakes:
        fake.on_frame = None
        await fake.__aexit__(None, None, None)
    cycles = s1.cycles - s0.cycles
    skipped = s1.skipped - s0.skipped
    missed = (s1.overruns - s0.overruns + skipped) / max(1, cycles + skipped)
    rates = [c / wall for c in counts] or [math.nan]
    return Row(
        viewers=n_viewers,
        missed_share=missed,
        period_error_p99_ms=s1.period_error_p99_s * 1e3,
        control_cpu_share=s1.cpu_share,
        rate_min_hz=min(rates),
        rate_median_hz=statistics.median(rates),
        service_cpu_share=(cpu1 - cpu0) / wall,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=20.0, help="per case (bounded to 120)")
    parser.add_argument("--rate", type=float, default=500.0, help="control rate, Hz")
    parser.add_argument("--repeat", type=int, default=1, help="rounds of (0, 1, 10) viewers")
    args = parser.parse_args()
    seconds = min(max(args.seconds, 2.0), 120.0)
    port = _free_port()
    settings = Settings(
        data_dir=Path(tempfile.mkdtemp(prefix="rehab-viewer-bench-")),
        robot=RobotMode.SIM,
        port=port,
        secret_key=secrets.token_urlsafe(48),
        admin_password=_PASSWORD,
        control_rate_hz=args.rate,
        lease_timeout_s=60.0,
        # Measure, do not trip: a loaded machine's stalls must not abort the session.
        sim_tolerate_stalls=True,
        argon2_time_cost=1,
        argon2_memory_kib=1024,
        login_attempts_per_minute=1000,
    )
    app = create_app(settings)
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        if not thread.is_alive():
            raise RuntimeError("the service did not start")
        time.sleep(0.05)
    stop = threading.Event()
    http = httpx.Client(base_url=f"http://127.0.0.1:{port}", trust_env=False, timeout=30.0)
    try:
        h, sid, cookie = _session(http)

        def heartbeat() -> None:
            while not stop.wait(2.0):
                http.post(f"/api/sessions/{sid}/heartbeat", headers=h)

        threading.Thread(target=heartbeat, daemon=True).start()
        time.sleep(2.0)  # the stiffness ramp
        threading.Thread(target=_move_the_arm, args=(app, stop), daemon=True).start()
        print(
            f"3D view in the service: control loop {args.rate:.0f} Hz (simulated arm, hybrid, "
            f"running), scene {settings.viewer_frame_rate_hz:.0f} Hz, {seconds:.0f} s per case, "
            f"{os.cpu_count()} CPUs"
        )
        print(
            f"{'viewers':>7} {'missed':>8} {'period err p99':>15} {'control CPU':>12} "
            f"{'scene rate min/med (Hz)':>24} {'service CPU':>12}"
        )
        for _ in range(max(1, args.repeat)):
            for n in (0, 1, 10):
                r = asyncio.run(_measure(app, port, cookie, n, seconds))
                print(
                    f"{r.viewers:>7} {100 * r.missed_share:>7.3f}% "
                    f"{r.period_error_p99_ms:>12.3f} ms {100 * r.control_cpu_share:>10.1f} % "
                    f"{r.rate_min_hz:>12.1f} / {r.rate_median_hz:<9.1f} "
                    f"{100 * r.service_cpu_share:>10.1f} %"
                )
        st = app.state.ctx.robot.latest()
        print(f"session still armed at the end: {bool(st and st.armed)}")
    finally:
        stop.set()
        http.close()
        server.should_exit = True
        thread.join(timeout=30.0)


if __name__ == "__main__":
    main()
