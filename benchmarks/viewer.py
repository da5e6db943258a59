"""Benchmark of the live 3D view through the authenticating proxy (loopback only, bounded).

Prints, for 1 and 10 connected wire-level clients: the scene update rate each client receives
(endpoint updates per second), the state-to-client latency (from the moment ``get_state``
produced a state to the moment a client decoded the frame carrying it; p50/p95), and the CPU
share of the service side (uvicorn + proxy + viser + render thread = process CPU minus the
benchmark clients' thread), as a fraction of one core.

Run: ``.venv/bin/python benchmarks/viewer.py [--seconds 5] [--rate 30]``. Clients run in this
process (one asyncio thread), so they share the GIL with the service: the latency is an upper
bound of what a browser on another machine would see.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import socket
import statistics
import threading
import time
from collections.abc import Callable

import numpy as np
import uvicorn

from backend.viewer.demo import DEMO_COOKIE, DemoArm, create_demo_app
from backend.viewer.state import ViewerState
from hardware.arm import forward_kinematics
from tests.backend.viewer.wire import FakeViewer, Message


class TimedDemo(DemoArm):
    """The demo arm, remembering when each state was produced (by its endpoint position)."""

    def __init__(self) -> None:
        super().__init__()
        self.produced: dict[tuple[float, float], float] = {}
        self._lock2 = threading.Lock()

    def state(self, now_s: float | None = None) -> ViewerState:
        s = super().state(now_s)
        t = time.perf_counter()
        p = forward_kinematics(self.geometry, s.q_rad)
        with self._lock2:
            self.produced[(float(p[0]), float(p[1]))] = t
            if len(self.produced) > 100_000:
                self.produced.clear()
        return s


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


async def _measure(
    port: int, demo: TimedDemo, cookies: list[str], n_clients: int, seconds: float
) -> dict[str, float]:
    latencies: list[float] = []
    counts = [0] * n_clients
    fakes = []

    def make_cb(i: int) -> Callable[[float, float, list[Message]], None]:
        def on_frame(t_sent: float, t_recv: float, messages: list[Message]) -> None:
            for m in messages:
                if m.get("type") == "SetPositionMessage" and m.get("name") == "/arm/endpoint":
                    x, y = m["position"][0], m["position"][1]
                    with demo._lock2:
                        t0 = demo.produced.get((x, y))
                    if t0 is not None:
                        latencies.append(t_recv - t0)
                    counts[i] += 1

        return on_frame

    for i in range(n_clients):
        fake = FakeViewer(
            f"ws://127.0.0.1:{port}/viewer/view",
            cookie=cookies[i % len(cookies)],
            origin=f"http://127.0.0.1:{port}",
        )
        await fake.__aenter__()
        await fake.send_camera()
        fakes.append(fake)
    await asyncio.sleep(1.5)  # connect, replay, settle
    for i, fake in enumerate(fakes):
        fake.messages.clear()
        fake.on_frame = make_cb(i)
    cpu0, main0, wall0 = _cpu_s(), time.thread_time(), time.perf_counter()
    await asyncio.sleep(seconds)
    cpu1, main1, wall1 = _cpu_s(), time.thread_time(), time.perf_counter()
    for fake in fakes:
        fake.on_frame = None
    wall = wall1 - wall0
    for fake in fakes:
        await fake.__aexit__(None, None, None)
    rates = [c / wall for c in counts]
    lat = np.array(latencies) * 1e3
    return {
        "rate_min_hz": min(rates),
        "rate_median_hz": statistics.median(rates),
        "lat_p50_ms": float(np.percentile(lat, 50)) if lat.size else float("nan"),
        "lat_p95_ms": float(np.percentile(lat, 95)) if lat.size else float("nan"),
        "service_cpu_share": ((cpu1 - cpu0) - (main1 - main0)) / wall,
        "clients_cpu_share": (main1 - main0) / wall,
        "samples": float(lat.size),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=5.0, help="per run (bounded to 60)")
    parser.add_argument("--rate", type=float, default=40.0, help="scene rate, 30 ... 60 Hz")
    args = parser.parse_args()
    seconds = min(max(args.seconds, 1.0), 60.0)
    port = _free_port()
    demo = TimedDemo()
    app, service, _ = create_demo_app(
        demo, allowed_origins=(f"http://127.0.0.1:{port}",), frame_rate_hz=args.rate
    )
    sessions = app.state.sessions
    cookies = [f"{DEMO_COOKIE}={sessions[demo.controller]}", f"{DEMO_COOKIE}={sessions['viewer']}"]
    server = uvicorn.Server(
        uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning", lifespan="on")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.02)
    try:
        print(f"viewer benchmark: scene rate {args.rate:.0f} Hz, {seconds:.0f} s per run, loopback")
        print(
            f"{'clients':>7} {'rate min/med (Hz)':>18} {'latency p50/p95 (ms)':>21} "
            f"{'service CPU':>12} {'clients CPU':>12} {'samples':>8}"
        )
        for n in (1, 10):
            r = asyncio.run(_measure(port, demo, cookies, n, seconds))
            print(
                f"{n:>7} {r['rate_min_hz']:>8.1f} / {r['rate_median_hz']:<7.1f} "
                f"{r['lat_p50_ms']:>9.1f} / {r['lat_p95_ms']:<9.1f} "
                f"{100 * r['service_cpu_share']:>10.1f} % {100 * r['clients_cpu_share']:>10.1f} % "
                f"{r['samples']:>8.0f}"
            )
        frame_ms = np.array(service.stats.frame_time_s) * 1e3
        print(
            f"render thread: {service.stats.frames} frames, build+apply p50 "
            f"{np.percentile(frame_ms, 50):.2f} ms, p95 {np.percentile(frame_ms, 95):.2f} ms, "
            f"overruns {service.stats.overruns}"
        )
    finally:
        server.should_exit = True
        thread.join(timeout=15.0)


if __name__ == "__main__":
    main()
