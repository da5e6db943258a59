"""Flood benchmark: does the e-stop stay fast, the session alive and the live stream at its
rate while anonymous and logged-in clients send the worst requests there are? (issue 15)

Starts its own service (``python -m backend`` on 127.0.0.1, the simulated arm, a temporary
data folder: :func:`benchmarks.service.running_service`) and runs two conditions in the same
minute, ``--cycles`` session cycles each:

* **baseline**: no flood;
* **flood**: a separate process (its own event loop, raw sockets) floods the service for the
  whole condition with, in parallel and bounded in count and time:
  oversized bodies (10 MB declared, streamed; and chunked without a length), deeply nested
  JSON (30 000 levels), the largest workspace maps the API computes (anonymous and logged
  in), wrong passwords, slow clients holding connections (a header byte a second), and
  WebSockets: a logged-in researcher opening many live streams that never read, and
  anonymous ones.

A cycle: a new session on one patient (calibrate, recover, arm, start), its lease heartbeat
every 0.5 s, ``--viewers`` live viewers reading the stream, ``--hold`` seconds, then the
session's e-stop. It reports per condition:

* e-stop request sent -> latched in the control process (the control process's e-stop event's
  monotonic time minus the send time; one clock on one machine): p50 / p99 / max over the
  cycles, and the answer's time;
* heartbeat gaps: the longest time between two answered lease heartbeats (sent every 0.5 s;
  the lease lasts ``lease_timeout_s``) - and whether any session ended otherwise than by its
  e-stop (an abort by a lost heartbeat or lease);
* the live stream's rate per viewer (messages the server stamped in the hold window / window;
  min and median over viewers and cycles; the service sends at 50 Hz);
* what the flood got (status counts) and its volume.

Targets (issue 15): e-stop latched p99 < 10 ms, no session aborted, stream >= 45 Hz.

With the e-stop gate (``--via both``, the default), two more conditions send the e-stop as the
session page does, to the gate and to the route at once (the gate's answer and the latch are
timed), and the flood adds forged capabilities sent to the gate itself.

Run: ``.venv/bin/python benchmarks/security_flood.py [--cycles 8] [--hold 2] [--viewers 4]
[--via route|gate|both]``.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import json
import multiprocessing
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parent))
from service import (  # the sibling benchmark (a script, not a package)
    ADMIN_PASSWORD,
    PRESCRIPTION,
    Window,
    _read_ws,
    python_speed_ms,
    running_service,
    seed,
)

RESEARCHER, RESEARCHER_PW = "bench.researcher", "benchmark-researcher-password"
MAP = {"q_rad": [0.5236, 0.5236], "kx_n_per_m": 1500, "ky_n_per_m": 1500, "method": "paper"}
MAPS = {"kx_n_per_m": 1000, "ky_n_per_m": 1000, "method": "paper", "step_rad": 0.0141}


@dataclass
class Cycle:
    sid: str
    t_estop_sent_s: float = 0.0
    estop_answer_s: float = 0.0
    estop_status: int = 0
    heartbeat_gap_max_s: float = 0.0
    viewer_rates_hz: list[float] = field(default_factory=list)
    latched_s: float | None = None
    ended: str = ""


# --------------------------------------------------------------------------- the flood


@dataclass
class FloodJob:
    host: str
    port: int
    token: str
    """A researcher's bearer token (logged-in flood: maps, WebSockets)."""
    seconds: float
    max_requests: int
    gate_port: int | None = None
    """The e-stop gate's port: junk capabilities are sent there too (the gate condition)."""


def _req(method: str, path: str, host: str, headers: dict[str, str], body: bytes = b"") -> bytes:
    lines = [f"{method} {path} HTTP/1.1", f"Host: {host}"]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    if body and "Transfer-Encoding" not in headers:
        lines.append(f"Content-Length: {len(body)}")
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + body


async def _status(reader: asyncio.StreamReader, timeout_s: float = 30.0) -> int:
    head = await asyncio.wait_for(reader.readuntil(b"\r\n\r\n"), timeout_s)
    return int(head[9:12])


async def _flood(job: FloodJob) -> dict[str, collections.Counter[str]]:  # noqa: C901 - benchmark script, read top to bottom
    counts: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    t_end = time.monotonic() + job.seconds
    sent = [0]
    host = f"{job.host}:{job.port}"
    auth = {"Authorization": f"Bearer {job.token}"}
    json_h = {"Content-Type": "application/json"}

    def more() -> bool:
        return time.monotonic() < t_end and sent[0] < job.max_requests

    async def one(kind: str, data: bytes, stream: bytes = b"", repeat: int = 0) -> None:
        """Send ``data`` then ``stream`` up to ``repeat`` times, until the server answers."""
        sent[0] += 1
        try:
            r, w = await asyncio.open_connection(job.host, job.port)
        except OSError as exc:
            counts[kind][type(exc).__name__] += 1
            return
        answer = asyncio.create_task(_status(r))
        # (a reset after the server refused the body is the expected answer: retrieved here)
        answer.add_done_callback(lambda t: t.cancelled() or t.exception())
        try:
            w.write(data)
            await w.drain()
            for _ in range(repeat):
                if answer.done():
                    break
                w.write(stream)
                await w.drain()
            counts[kind][str(await answer)] += 1
        except (OSError, asyncio.IncompleteReadError, TimeoutError) as exc:
            counts[kind][type(exc).__name__] += 1
        finally:
            answer.cancel()
            w.close()

    async def worker(kind: str, make: Any, parallel: int) -> None:
        async def loop() -> None:
            while more():
                await make(kind)

        await asyncio.gather(*(loop() for _ in range(parallel)))

    big_head = _req(
        "POST",
        "/api/stiffness/map",
        host,
        {**json_h, "Content-Length": str(10_000_000)},
    )
    chunk = b"[" + b"0.5," * 16_000 + b"0.5]"
    chunked_head = _req(
        "POST", "/api/stiffness/map", host, {**json_h, "Transfer-Encoding": "chunked"}
    )
    chunked_piece = f"{len(chunk):x}\r\n".encode() + chunk + b"\r\n"
    depth = 30_000
    nested = ('{"q_rad": ' + "[" * depth + "]" * depth + ', "kx_n_per_m": 1}').encode()
    maps = json.dumps(MAPS).encode()
    login = b"username=admin&password=wrong-password-flood"
    form = {"Content-Type": "application/x-www-form-urlencoded"}

    async def oversized(kind: str) -> None:
        await one(kind, big_head, b"0.5," * 16_384, repeat=160)  # up to 10 MB

    async def chunked(kind: str) -> None:
        await one(kind, chunked_head, chunked_piece, repeat=160)

    async def deep(kind: str) -> None:
        await one(kind, _req("POST", "/api/stiffness/map", host, json_h, nested))

    async def maps_anon(kind: str) -> None:
        await one(kind, _req("POST", "/api/stiffness/maps", host, json_h, maps))

    async def maps_auth(kind: str) -> None:
        await one(kind, _req("POST", "/api/stiffness/maps", host, {**json_h, **auth}, maps))

    async def logins(kind: str) -> None:
        await one(kind, _req("POST", "/api/auth/token", host, form, login))

    async def slow(kind: str) -> None:
        """Hold a connection sending one header byte a second (until the phase ends)."""
        sent[0] += 1
        try:
            r, w = await asyncio.open_connection(job.host, job.port)
        except OSError as exc:
            counts[kind][type(exc).__name__] += 1
            await asyncio.sleep(0.5)
            return
        try:
            for b in b"POST /api/stiffness/map HTTP/1.1\r\nHost: x\r\nX-Slow: " + b"a" * 200:
                if not more() or r.at_eof():
                    break
                w.write(bytes([b]))
                await w.drain()
                await asyncio.sleep(1.0)
            counts[kind]["held to the end" if not r.at_eof() else "closed by server"] += 1
        except OSError as exc:
            counts[kind][type(exc).__name__] += 1
        finally:
            w.close()

    async def sockets(kind: str, headers: dict[str, str]) -> None:
        sent[0] += 1
        try:
            async with websockets.connect(
                f"ws://{host}/api/sessions/00000000-0000-0000-0000-000000000000/live"
                if not headers
                else f"ws://{host}/api/sessions/{job_sid[0]}/live",
                additional_headers=headers,
                open_timeout=20,
                max_queue=1,  # never read: the server's queue for this client fills
            ):
                counts[kind]["open (never reads)"] += 1
                while more():
                    await asyncio.sleep(0.5)
        except Exception as exc:  # noqa: BLE001 - refused (403 on the handshake) or closed
            counts[kind][type(exc).__name__] += 1
            await asyncio.sleep(0.2)

    job_sid = [""]
    async with httpx.AsyncClient(base_url=f"http://{host}/api", timeout=30) as c:
        r = await c.get("/robot", headers=auth)
        job_sid[0] = r.json().get("active_session_id") or ""

    async def ws_auth(kind: str) -> None:
        await sockets(kind, auth)

    gate_junk = b"eyJhbGciOiJIUzI1NiJ9." + b"x" * 600 + b".forged"

    async def gate(kind: str) -> None:
        sent[0] += 1
        try:
            r, w = await asyncio.open_connection(job.host, job.gate_port)
        except OSError as exc:
            counts[kind][type(exc).__name__] += 1
            await asyncio.sleep(0.05)
            return
        try:
            w.write(_req("POST", "/gate/estop", host, {"Content-Type": "text/plain"}, gate_junk))
            await w.drain()
            counts[kind][str(await _status(r))] += 1
        except (OSError, asyncio.IncompleteReadError, TimeoutError) as exc:
            counts[kind][type(exc).__name__] += 1
        finally:
            w.close()

    gate_workers = (
        [] if job.gate_port is None else [worker("forged capability at the gate", gate, 8)]
    )

    async def ws_anon(kind: str) -> None:
        await sockets(kind, {})

    await asyncio.gather(
        worker("oversized 10 MB (Content-Length)", oversized, 4),
        worker("oversized chunked", chunked, 4),
        worker("nested JSON 30 000 deep", deep, 4),
        worker("max-size map, anonymous", maps_anon, 3),
        worker("max-size map, logged in", maps_auth, 3),
        worker("wrong password", logins, 4),
        worker("slow client", slow, 40),
        worker("live WebSocket, logged in", ws_auth, 20),
        worker("live WebSocket, anonymous", ws_anon, 10),
        *gate_workers,
    )
    return counts


def flood_main(job: FloodJob, results: Any) -> None:
    """Entry point of the flood's process."""
    try:
        out: Any = {k: dict(v) for k, v in asyncio.run(_flood(job)).items()}
    except Exception as exc:  # noqa: BLE001 - reported, not hidden
        out = {"flood failed": {repr(exc): 1}}
    results.put(out)


# --------------------------------------------------------------------------- the cycles


async def _cycle(  # noqa: C901 - benchmark script, read top to bottom
    c: httpx.AsyncClient,
    url: str,
    h: dict[str, str],
    pid: str,
    rx_id: str,
    args: Any,
    gate: dict[str, Any] | None = None,
) -> Cycle:
    r = await c.post(f"/patients/{pid}/sessions", json={"prescription_id": rx_id}, headers=h)
    cy = Cycle(sid=r.raise_for_status().json()["id"])
    for action in ("calibrate", "recover", "arm", "start"):
        for _ in range(5):
            r = await c.post(f"/sessions/{cy.sid}/{action}", headers=h)
            if r.status_code == 200 or "not answering" not in r.text:  # (no fresh reading)
                break
            await asyncio.sleep(0.3)
        if r.status_code != 200:
            raise RuntimeError(f"{action}: {r.status_code} {r.text}")
    stop = asyncio.Event()

    async def heartbeats() -> None:
        last = time.monotonic()
        while not stop.is_set():
            r = await c.post(f"/sessions/{cy.sid}/heartbeat", headers=h)
            now = time.monotonic()
            if r.status_code == 200:
                cy.heartbeat_gap_max_s = max(cy.heartbeat_gap_max_s, now - last)
                last = now
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.5)

    hb = asyncio.create_task(heartbeats())
    ws_base = "ws://" + url.removeprefix("http://") + "/api"
    viewers = [
        await websockets.connect(
            f"{ws_base}/sessions/{cy.sid}/live",
            additional_headers=h,
            origin=websockets.Origin(url),
            open_timeout=30,
        )
        for _ in range(args.viewers)
    ]
    win, done = Window(), asyncio.Event()
    readers = [asyncio.create_task(_read_ws(w, win, done)) for w in viewers]
    await asyncio.sleep(0.5)
    win.t0_wall_s = time.time()
    await asyncio.sleep(args.hold)
    win.t1_wall_s = time.time()
    if gate is None:
        cy.t_estop_sent_s = time.monotonic()
        r = await c.post(f"/sessions/{cy.sid}/estop", headers=h)
        cy.estop_answer_s, cy.estop_status = time.monotonic() - cy.t_estop_sent_s, r.status_code
    else:  # as the session page: the gate and the route at once; the gate's answer timed
        host = url.removeprefix("http://").split(":")[0]
        async with httpx.AsyncClient(timeout=60) as g:
            cy.t_estop_sent_s = time.monotonic()
            route = asyncio.create_task(c.post(f"/sessions/{cy.sid}/estop", headers=h))
            r = await g.post(f"http://{host}:{gate['port']}/gate/estop", content=gate["capability"])
            cy.estop_answer_s, cy.estop_status = time.monotonic() - cy.t_estop_sent_s, r.status_code
            await route
    stop.set()
    await hb
    await asyncio.sleep(0.5)
    # An e-stop stops the session (it could resume in place); this one ends it, so that the
    # next cycle's session takes the robot at once.
    s = (await c.get(f"/sessions/{cy.sid}", headers=h)).raise_for_status().json()
    cy.ended = f"{s['state']}: {s.get('stop_reason') or s.get('abort_reason')}"
    await c.post(f"/sessions/{cy.sid}/end", headers=h)
    done.set()
    for res in await asyncio.gather(*readers):
        cy.viewer_rates_hz.append(res.messages / (win.t1_wall_s - win.t0_wall_s))
    for w in viewers:
        await w.close()
    return cy


async def _finish(c: httpx.AsyncClient, h: dict[str, str], cy: Cycle) -> None:
    ev = (await c.get(f"/sessions/{cy.sid}/events", headers=h)).raise_for_status().json()
    latched = [
        e["t_monotonic_s"]
        for e in ev
        if e["source"] == "control"
        and e["kind"] == "fault"
        and "e-stop" in e["message"]
        and (e["t_monotonic_s"] or 0.0) >= cy.t_estop_sent_s
    ]
    cy.latched_s = (min(latched) - cy.t_estop_sent_s) if latched else None


async def run(args: argparse.Namespace, data_dir: Path) -> None:
    env = {"REHAB_LIVE_CONNECTIONS_PER_USER": "8"}
    if args.gate_nice is not None:
        env["REHAB_GATE_NICE"] = str(args.gate_nice)
    for attempt in range(3):  # a loaded shared machine may miss running_service's deadline
        try:
            folder = data_dir / str(attempt)
            folder.mkdir()
            with running_service(folder, rate_hz=500.0, env=env) as (url, _):
                return await _run(args, url)
        except RuntimeError as exc:
            if "did not start" not in str(exc) or attempt == 2:
                raise
            print(f"  the service did not start in time (attempt {attempt + 1}); again")
    raise RuntimeError("unreachable")


async def _run(args: argparse.Namespace, url: str) -> None:
    await asyncio.sleep(1.0)
    async with httpx.AsyncClient(base_url=url + "/api", timeout=60) as c:
        h, pid, _sid = await seed(c)
        r = await c.post("/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        admin = {"Authorization": f"Bearer {r.raise_for_status().json()['access_token']}"}
        user = {"username": RESEARCHER, "password": RESEARCHER_PW, "role": "researcher"}
        (await c.post("/users", json=user, headers=admin)).raise_for_status()
        r = await c.post("/auth/token", data={"username": RESEARCHER, "password": RESEARCHER_PW})
        token = r.raise_for_status().json()["access_token"]
        r = await c.post(f"/patients/{pid}/prescriptions", json=PRESCRIPTION, headers=h)
        rx_id = r.raise_for_status().json()["id"]
        results: dict[str, tuple[list[Cycle], Any]] = {}
        gate = (await c.get("/robot", headers=h)).raise_for_status().json()["estop_gate"]
        names = ["baseline", "flood"]
        if gate is not None and args.via in ("gate", "both"):
            names += ["baseline, e-stop via the gate", "flood, e-stop via the gate"]
        if args.via == "gate":
            names = names[2:]
        for name in names:
            via_gate = name.endswith("via the gate")
            flood = None
            if name.startswith("flood"):
                mp = multiprocessing.get_context("spawn")
                q: Any = mp.Queue()
                host, port = url.removeprefix("http://").split(":")
                seconds = args.cycles * (args.hold + 4.0)
                job = FloodJob(
                    host,
                    int(port),
                    token,
                    seconds,
                    args.max_flood_requests,
                    gate_port=gate["port"] if via_gate and gate is not None else None,
                )
                flood = (mp.Process(target=flood_main, args=(job, q)), q)
                flood[0].start()
                await asyncio.sleep(2.0)  # the flood is under way
            cycles = []
            t0 = time.monotonic()
            for _ in range(args.cycles):
                cycles.append(await _cycle(c, url, h, pid, rx_id, args, gate if via_gate else None))
            wall = time.monotonic() - t0
            counts = None
            if flood is not None:
                counts = await asyncio.to_thread(flood[1].get, True, 600)
                await asyncio.to_thread(flood[0].join, 30)
            for cy in cycles:
                await _finish(c, h, cy)
            results[name] = (cycles, (counts, wall))
    report(args, results)


def _ms(xs: list[float], q: float) -> str:
    if not xs:
        return "n/a"
    ys = sorted(xs)
    return f"{1e3 * ys[min(len(ys) - 1, round(q * (len(ys) - 1)))]:.1f}"


def report(args: argparse.Namespace, results: dict[str, tuple[list[Cycle], Any]]) -> None:
    for name, (cycles, (counts, wall)) in results.items():
        lat = [cy.latched_s for cy in cycles if cy.latched_s is not None]
        ans = [cy.estop_answer_s for cy in cycles]
        rates = [r for cy in cycles for r in cy.viewer_rates_hz]
        gaps = [cy.heartbeat_gap_max_s for cy in cycles]
        not_estop = [cy.ended for cy in cycles if "e-stop" not in cy.ended.lower()]
        print(f"\n{name}: {len(cycles)} session cycles in {wall:.1f} s")
        print(
            f"  e-stop sent -> latched in the control process: p50 {_ms(lat, 0.5)} ms, "
            f"p99 {_ms(lat, 0.99)} ms, max {_ms(lat, 1.0)} ms (n={len(lat)}; "
            f"{len(cycles) - len(lat)} without a latch event); answer p50 {_ms(ans, 0.5)} ms, "
            f"max {_ms(ans, 1.0)} ms; statuses {sorted({cy.estop_status for cy in cycles})}"
        )
        print(
            f"  heartbeat gaps (answered every 0.5 s): max {_ms(gaps, 1.0)} ms, "
            f"median of the cycles' max {_ms(gaps, 0.5)} ms"
        )
        print(
            "  sessions ended otherwise than by their e-stop: "
            + (", ".join(not_estop) if not_estop else "none")
        )
        if rates:
            print(
                f"  live stream per viewer ({args.viewers} viewers): min {min(rates):.1f} Hz, "
                f"median {statistics.median(rates):.1f} Hz"
            )
        if counts:
            print("  what the flood got:")
            for kind, c in counts.items():
                total = sum(c.values())
                print(f"    {kind:<34} {total:6d}  {dict(sorted(c.items()))}")
    print("\ntargets: e-stop latched p99 < 10 ms; no session aborted; stream >= 45 Hz")


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--cycles", type=int, default=8, help="session cycles per condition (1-50)")
    ap.add_argument("--hold", type=float, default=2.0, help="seconds a session runs (1-10)")
    ap.add_argument("--viewers", type=int, default=4, help="live viewers per session (1-8)")
    ap.add_argument(
        "--max-flood-requests", type=int, default=20_000, help="the flood's bound on requests"
    )
    ap.add_argument(
        "--via",
        choices=("route", "gate", "both"),
        default="both",
        help="the e-stop's path: the service's route, the e-stop gate, or each in turn",
    )
    ap.add_argument(
        "--gate-nice",
        type=int,
        default=None,
        help="the e-stop gate's niceness (REHAB_GATE_NICE; default the service's, 0)",
    )
    args = ap.parse_args()
    args.cycles = min(max(args.cycles, 1), 50)
    args.hold = min(max(args.hold, 1.0), 10.0)
    args.viewers = min(max(args.viewers, 1), 8)
    print("security flood benchmark (loopback; the flood shares the machine with the service)")
    print(f"  a fixed Python workload (python_speed_ms): {python_speed_ms():.1f} ms at the start")
    with tempfile.TemporaryDirectory(prefix="rehab-flood-") as tmp:
        asyncio.run(run(args, Path(tmp)))
    print(f"  the same workload: {python_speed_ms():.1f} ms at the end (lower is faster)")


if __name__ == "__main__":
    main()
