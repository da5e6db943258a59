"""Load benchmark of the therapist service on loopback (bounded; starts and stops its own
service: ``python -m backend`` with the simulated arm in a temporary data folder).

With one simulated session running the whole time it measures phases of ``--seconds``:

* **idle**: the session alone (its heartbeats and recording), no viewers, no REST load;
* **load**: ``--clients`` live WebSocket viewers (50 Hz stream) and, at the same time,
  ``--clients`` concurrent REST clients cycling through four endpoints, stopped at the end of
  the phase (or after ``--requests`` per endpoint). By default each client is a closed loop
  (its next request leaves when the answer came: the figures are the service's saturation);
  ``--rest-rate-hz R`` paces each client at R requests/s instead (latency counted from the
  intended send time). The REST clients run in a process of their own, on raw HTTP/1.1
  keep-alive sockets: an httpx client cost more CPU per request than the service did;
* with ``--breakdown``, between them: the viewers alone (**ws**), the REST clients alone
  (**rest**);
* **estop** (3 s, last: it ends the session): the same load, and 1.5 s into it the
  controlling therapist's session e-stop; it prints when the control process latched it
  (its event's monotonic time minus the send time; one clock on one machine) and when the
  answer came.

It prints: REST p50/p99 latency per endpoint and over all, and the rate served; per-client
WebSocket delivered rate (min / median; messages the server stamped inside the window),
latency from ``t_server_s`` to receipt (p50/p95) and sequence gaps; the CPU share of the
service and control processes (``/proc/<pid>/stat``, 1.0 = one core), of the clients, and of
the whole machine with the time the hypervisor stole (``/proc/stat``); the recording
samples persisted per second (``recording_samples`` of the session over each phase) and a
micro-benchmark of the recording path (``encode_chunk`` + one committed insert per 1 kHz
second into the service's SQLite file, after the service stopped: one writer at a time);
and the control loop's missed-deadline share in each phase, from the session's black-box
CSV (a cycle missed its deadline when ``period_error_s`` exceeds one period).

The viewers run in this process (one asyncio loop), the REST clients in another, on the same
machine as the service: their CPU competes with the service's, so the figures are upper
bounds of what the service alone would answer.

Run: ``.venv/bin/python benchmarks/service.py [--seconds 10] [--clients 20] [--breakdown]
[--rest-rate-hz 5]``.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import csv
import io
import json
import math
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import websockets
from numpy.typing import NDArray
from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import RecordingChunk
from backend.app.recording import CODEC_ID, decode_chunk, encode_chunk

ROOT = Path(__file__).resolve().parents[1]
ADMIN_PASSWORD = "benchmark-admin-password"
THERAPIST, PASSWORD = "bench.therapist", "benchmark-therapist-password"
PRESCRIPTION = {
    "q_rad": [0.5236, 0.5236],
    "kx_n_per_m": 800.0,
    "ky_n_per_m": 800.0,
    "displacement_m": [0.0, 0.02],
    "method": "hybrid",
    "activate": True,
}
MAP_REQUEST = {k: v for k, v in PRESCRIPTION.items() if k != "activate"}
NEED_HZ = 1000.0
"""The recording rate the service must sustain (1 kHz control loop)."""
CLK_TCK = os.sysconf("SC_CLK_TCK")
WS_GRACE_S = 2.0
"""After a window, how long a message produced in it may still arrive and count."""


# ---------------------------------------------------------------------------- the service


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def running_service(
    data_dir: Path, *, rate_hz: float, env: dict[str, str] | None = None
) -> Iterator[tuple[str, int]]:
    """``python -m backend`` on a free port: yields (base URL, pid); stopped on exit. ``env``:
    more ``REHAB_*`` settings (they win over the defaults here)."""
    port = _free_port()
    env = {
        **os.environ,
        "REHAB_PORT": str(port),
        "REHAB_GATE_PORT": str(_free_port()),
        "REHAB_DATA_DIR": str(data_dir),
        "REHAB_ADMIN_PASSWORD": ADMIN_PASSWORD,
        "REHAB_CONTROL_RATE_HZ": f"{rate_hz:g}",
        "REHAB_SIM_TOLERATE_STALLS": "true",  # measure the misses, do not abort on them
        "REHAB_ARGON2_MEMORY_KIB": "8192",
        "REHAB_ARGON2_TIME_COST": "1",
        # all viewers log in as one user: the per-user cap on live streams (8) would refuse them
        "REHAB_LIVE_CONNECTIONS_PER_USER": "100",
        **(env or {}),
    }
    log = data_dir / "service.log"
    with open(log, "wb") as log_f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "backend"], env=env, cwd=ROOT, stdout=log_f, stderr=log_f
        )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            with contextlib.suppress(httpx.TransportError):
                if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                    break
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the service did not start:\n{log.read_text()[-3000:]}")
            time.sleep(0.2)
        yield url, proc.pid
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def cpu_s(pid: int) -> float:
    """User + system CPU seconds of a process (``/proc/<pid>/stat`` utime + stime)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK


def machine_cpu_s() -> dict[str, float]:
    """CPU seconds of the whole machine (``/proc/stat``): idle (idle + iowait; busy is the
    rest: on this VM the user/system fields missed a real-time process's time) and stolen by
    the hypervisor (a VM's neighbours)."""
    f = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:9]]
    return {"idle": (f[3] + f[4]) / CLK_TCK, "steal": f[7] / CLK_TCK}


def children(pid: int) -> list[int]:
    """The direct children of ``pid`` (the control process is one)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError, IndexError):
            if int(stat.read_text().rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(stat.parent.name))
    return out


def control_pid(service_pid: int) -> int:
    """The control process: the child that has used the most CPU (it spins on deadlines)."""
    kids = children(service_pid)
    if not kids:
        raise RuntimeError("the service has no control process")
    return max(kids, key=cpu_s)


# ---------------------------------------------------------------------------- measurements


@dataclass
class WsResult:
    """What one live client received in a phase."""

    messages: int = 0
    latencies_s: list[float] = field(default_factory=list)
    seq_gaps: int = 0
    loop_rates_hz: list[float] = field(default_factory=list)


@dataclass
class Phase:
    """What one phase measured (monotonic window, CPU seconds, recorded samples, clients)."""

    name: str
    with_ws: bool
    with_rest: bool
    estop_at_s: float | None = None
    """Send the session's e-stop this long into the window (the session ends there)."""
    seconds: float | None = None
    """The window (default: ``--seconds``)."""
    t0_s: float = 0.0
    t1_s: float = 0.0
    cpu0: dict[str, float] = field(default_factory=dict)
    cpu1: dict[str, float] = field(default_factory=dict)
    samples0: int = 0
    samples1: int = 0
    rest: dict[str, list[float]] = field(default_factory=dict)
    rest_errors: int = 0
    rest_busy_s: float = 0.0
    """From the first request sent to the last answer received."""
    rest_cpu_s: float = 0.0
    """CPU seconds of the REST client process."""
    ws: list[WsResult] = field(default_factory=list)
    client_loop_lag_s: list[float] = field(default_factory=list)

    @property
    def wall_s(self) -> float:
        return self.t1_s - self.t0_s

    def cpu_share(self, who: str) -> float:
        if who == "rest clients":
            return self.rest_cpu_s / self.wall_s
        if who == "machine":
            return (os.cpu_count() or 1) - self.cpu_share("idle")
        return (self.cpu1[who] - self.cpu0[who]) / self.wall_s

    @property
    def persisted_hz(self) -> float:
        return (self.samples1 - self.samples0) / self.wall_s


class Bench:
    """One benchmark run against a started service."""

    def __init__(
        self, url: str, service_pid: int, *, clients: int, seconds: float, requests: int
    ) -> None:
        self.url = url
        self.api = url + "/api"
        self.ws_base = "ws://" + url.removeprefix("http://") + "/api"
        self.requests = requests
        self.rest_rate_hz = 0.0
        self.estop: tuple[float, float, int] | None = None
        """(sent at, answered after s, HTTP status) of the e-stop under load."""
        self.lost: str | None = None
        self.t_start_s = time.monotonic()
        self.pids = {"service": service_pid, "control": control_pid(service_pid)}
        self.clients = clients
        self.seconds = seconds
        self.headers: dict[str, str] = {}
        self.sid = ""
        self.pid = ""

    def _cpu(self) -> dict[str, float]:
        t = os.times()
        return {
            **{who: cpu_s(pid) for who, pid in self.pids.items()},
            "bench": t.user + t.system,
            **machine_cpu_s(),
        }

    async def setup(self, c: httpx.AsyncClient) -> None:
        """A therapist, 20 patients, a prescription, and a running session."""
        self.headers, self.pid, self.sid = await seed(c)
        h = self.headers
        for action in ("calibrate", "recover", "arm", "start"):
            r = await c.post(f"/sessions/{self.sid}/{action}", headers=h)
            if r.status_code != 200:
                raise RuntimeError(f"{action}: {r.status_code} {r.text}")
        self.t_start_s = time.monotonic()

    async def samples(self, c: httpx.AsyncClient) -> int:
        r = await c.get(f"/sessions/{self.sid}", headers=self.headers)
        return int(r.raise_for_status().json()["recording_samples"])

    async def heartbeats(self, c: httpx.AsyncClient, stop: asyncio.Event) -> None:
        """Renew the lease every 0.5 s; a refusal ends the session's part of the run."""
        while not stop.is_set() and self.estop is None:
            r = await c.post(f"/sessions/{self.sid}/heartbeat", headers=self.headers)
            if self.estop is not None:
                return  # the e-stop ended the session while this was on its way
            if r.is_error:
                s = (await c.get(f"/sessions/{self.sid}", headers=self.headers)).json()
                self.lost = (
                    f"at +{time.monotonic() - self.t_start_s:.1f} s the heartbeat got "
                    f"{r.status_code}: session {s['state']}: {s['abort_reason']}"
                )
                return
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stop.wait(), 0.5)

    async def phase(self, c: httpx.AsyncClient, ph: Phase) -> Phase:
        """Run one phase of ``seconds`` with the live viewers and/or the REST clients."""
        ws: list[websockets.ClientConnection] = []
        win = Window()
        done = asyncio.Event()
        readers = []
        if ph.with_ws:  # connect and read first: the connection time is not in the window
            for _ in range(self.clients):
                w = await websockets.connect(
                    f"{self.ws_base}/sessions/{self.sid}/live",
                    additional_headers=self.headers,
                    origin=websockets.Origin(self.url),
                    open_timeout=20,
                )
                ws.append(w)
                readers.append(asyncio.create_task(_read_ws(w, win, done)))
            await asyncio.sleep(1.0)
        seconds = ph.seconds or self.seconds
        rest = await self.start_rest(seconds) if ph.with_rest else None
        ph.samples0, ph.cpu0 = await self.samples(c), self._cpu()
        ph.t0_s, win.t0_wall_s = time.monotonic(), time.time()
        t_end = ph.t0_s + seconds
        lag = asyncio.create_task(_loop_lag(t_end))
        estop = None
        if ph.estop_at_s is not None:
            estop = asyncio.create_task(self.estop_after(c, ph.estop_at_s))
        if rest is not None:
            await self.finish_rest(ph, *rest)
        await asyncio.sleep(max(0.0, t_end - time.monotonic()))
        if estop is not None:
            await estop
        ph.t1_s, win.t1_wall_s, ph.cpu1 = time.monotonic(), time.time(), self._cpu()
        ph.client_loop_lag_s = await lag
        ph.samples1 = await self.samples(c)
        await asyncio.sleep(WS_GRACE_S if ws else 0.0)  # late messages of the window arrive
        done.set()
        ph.ws = list(await asyncio.gather(*readers))
        for w in ws:
            await w.close()
        return ph

    async def estop_after(self, c: httpx.AsyncClient, delay_s: float) -> None:
        """The controlling therapist's session e-stop, ``delay_s`` into the window."""
        await asyncio.sleep(delay_s)
        t_send = time.monotonic()
        r = await c.post(f"/sessions/{self.sid}/estop", headers=self.headers)
        self.estop = (t_send, time.monotonic() - t_send, r.status_code)

    async def start_rest(self, seconds: float) -> tuple[Any, Any, Any]:
        """Start the REST clients' process (:func:`rest_clients_main`) and wait until it is
        ready; they run for ``seconds`` from the go signal. They do not share this process's
        event loop with the live viewers, and speak HTTP/1.1 on raw sockets (an httpx client
        used more CPU per request than the service, on the same two cores)."""
        import multiprocessing

        job = rest_job(
            self.url,
            self.headers,
            self.pid,
            self.sid,
            clients=self.clients,
            rate_hz=self.rest_rate_hz,
            max_per_endpoint=self.requests,
            seconds=seconds,
        )
        ctx = multiprocessing.get_context("spawn")
        results: Any = ctx.Queue()
        go = ctx.Event()
        proc = ctx.Process(target=rest_clients_main, args=(job, go, results), name="rest-clients")
        proc.start()
        ready = await asyncio.to_thread(results.get, True, 60)
        if ready != "ready":
            raise RuntimeError(f"the REST clients did not start: {ready}")
        return proc, go, results

    async def finish_rest(self, ph: Phase, proc: Any, go: Any, results: Any) -> None:
        """Give the go signal; collect the clients' figures when they are done."""
        go.set()
        out: RestResult = await asyncio.to_thread(results.get, True, 300)
        await asyncio.to_thread(proc.join, 10)
        ph.rest, ph.rest_errors, ph.rest_busy_s = out.latencies_s, out.errors, out.busy_s
        ph.rest_cpu_s = out.cpu_s
        if out.failure:
            raise RuntimeError(f"the REST clients failed: {out.failure}")


def _raw_request(
    method: str, path: str, host: str, headers: dict[str, str], body: dict[str, Any] | None
) -> bytes:
    """One HTTP/1.1 keep-alive request, encoded once."""
    data = b"" if body is None else json.dumps(body).encode()
    lines = [f"{method} {path} HTTP/1.1", f"Host: {host}", "Accept: application/json"]
    lines += [f"{k}: {v}" for k, v in headers.items()]
    if body is not None:
        lines += ["Content-Type: application/json", f"Content-Length: {len(data)}"]
    return ("\r\n".join(lines) + "\r\n\r\n").encode() + data


@dataclass
class RestJob:
    """What the REST client process does."""

    host: str
    port: int
    requests: list[bytes]
    names: list[str]
    clients: int
    rate_hz: float
    """Requests per second per client; 0: closed loop (the next as soon as the answer came)."""
    max_per_endpoint: int
    seconds: float


@dataclass
class RestResult:
    latencies_s: dict[str, list[float]]
    errors: int
    busy_s: float
    cpu_s: float
    failure: str = ""


def rest_clients_main(job: RestJob, go: Any, results: Any) -> None:
    """Entry point of the REST client process: say "ready", wait for ``go``, run the clients,
    put one :class:`RestResult`."""
    results.put("ready")
    go.wait(120)
    t = os.times()
    try:
        lat, errors, busy_s = asyncio.run(_rest_clients(job))
        failure = ""
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which stops the benchmark
        lat, errors, busy_s, failure = {}, 0, 0.0, repr(exc)
    t1 = os.times()
    cpu = (t1.user + t1.system) - (t.user + t.system)
    results.put(RestResult(lat, errors, busy_s, cpu, failure))


async def _rest_clients(job: RestJob) -> tuple[dict[str, list[float]], int, float]:
    out: dict[str, list[float]] = {n: [] for n in job.names}
    errors = [0]
    t0 = time.monotonic()
    t_end = t0 + job.seconds
    cap = job.max_per_endpoint * len(job.requests)
    sent = [0]

    async def client(k: int) -> None:
        reader, writer = await asyncio.open_connection(job.host, job.port)
        period = 1.0 / job.rate_hz if job.rate_hz > 0 else 0.0
        due = time.perf_counter() + (period * k / job.clients)  # spread the paced clients
        i = k
        try:
            while time.monotonic() < t_end and sent[0] < cap:
                if period:
                    await asyncio.sleep(max(0.0, due - time.perf_counter()))
                    t_send = due  # from the intended send time: a late answer delays no sample
                    due += period
                else:
                    t_send = time.perf_counter()
                sent[0] += 1
                j = i % len(job.requests)
                i += 1
                writer.write(job.requests[j])
                head = await reader.readuntil(b"\r\n\r\n")
                status = int(head[9:12])
                lower = head.lower()
                at = lower.find(b"content-length:")
                if at < 0:
                    raise RuntimeError(f"no Content-Length in {head[:200]!r}")
                length = int(lower[at + 15 : lower.find(b"\r\n", at)])
                await reader.readexactly(length)
                out[job.names[j]].append(time.perf_counter() - t_send)
                errors[0] += int(status >= 400)
        finally:
            writer.close()

    await asyncio.gather(*(client(k) for k in range(job.clients)))
    return out, errors[0], time.monotonic() - t0


async def seed(c: httpx.AsyncClient) -> tuple[dict[str, str], str, str]:
    """A therapist, 20 patients, a prescription and a session (created, not started) on the
    service ``c`` talks to: (the therapist's headers, the last patient's id, the session id)."""
    r = await c.post("/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
    admin = {"Authorization": f"Bearer {r.raise_for_status().json()['access_token']}"}
    user = {"username": THERAPIST, "password": PASSWORD, "role": "therapist"}
    (await c.post("/users", json=user, headers=admin)).raise_for_status()
    r = await c.post("/auth/token", data={"username": THERAPIST, "password": PASSWORD})
    h = {"Authorization": f"Bearer {r.raise_for_status().json()['access_token']}"}
    pid = ""
    for _ in range(20):
        r = await c.post("/patients", json={"affected_side": "left"}, headers=h)
        pid = r.raise_for_status().json()["id"]
    r = await c.post(f"/patients/{pid}/prescriptions", json=PRESCRIPTION, headers=h)
    rx = r.raise_for_status().json()
    r = await c.post(f"/patients/{pid}/sessions", json={"prescription_id": rx["id"]}, headers=h)
    return h, pid, r.raise_for_status().json()["id"]


def rest_job(
    url: str,
    headers: dict[str, str],
    pid: str,
    sid: str,
    *,
    clients: int,
    rate_hz: float,
    max_per_endpoint: int,
    seconds: float,
) -> RestJob:
    """The REST clients' work on the four endpoints (the patient ``pid``, the session ``sid``)."""
    endpoints: list[tuple[str, str, dict[str, Any] | None]] = [
        ("GET", "/patients", None),
        ("GET", f"/patients/{pid}/prescriptions", None),
        ("POST", "/stiffness/map", MAP_REQUEST),
        ("GET", f"/sessions/{sid}", None),
    ]
    host, port = url.removeprefix("http://").split(":")
    return RestJob(
        host=host,
        port=int(port),
        requests=[_raw_request(m, "/api" + p, host, headers, b) for m, p, b in endpoints],
        names=[f"{m} {p}" for m, p, _ in endpoints],
        clients=clients,
        rate_hz=rate_hz,
        max_per_endpoint=max_per_endpoint,
        seconds=seconds,
    )


@dataclass
class Window:
    """A phase's window in wall-clock time (the clock of ``t_server_s``)."""

    t0_wall_s: float = math.inf
    t1_wall_s: float = math.inf


async def _read_ws(ws: websockets.ClientConnection, win: Window, done: asyncio.Event) -> WsResult:
    """Read from the connection on (never let it back up); keep the messages the server
    produced inside the window and received before ``done``."""
    res = WsResult()
    last_seq: int | None = None
    while not done.is_set():
        try:
            raw = await asyncio.wait_for(ws.recv(), 0.2)  # recv() is cancellation-safe
        except TimeoutError:
            continue
        t = time.time()
        m = json.loads(raw)
        t_server_s = float(m["t_server_s"])
        if not win.t0_wall_s <= t_server_s < win.t1_wall_s:
            continue
        res.messages += 1
        res.latencies_s.append(t - t_server_s)
        seq = int(m["seq"])
        if last_seq is not None and seq != last_seq + 1:
            res.seq_gaps += 1
        last_seq = seq
        if m.get("robot"):
            res.loop_rates_hz.append(float(m["robot"]["loop_rate_hz"]))
    return res


async def _loop_lag(t_end_s: float, period_s: float = 0.01) -> list[float]:
    """How late this process's own event loop wakes up (the clients' share of the latency)."""
    out = []
    while time.monotonic() < t_end_s:
        t0 = time.monotonic()
        await asyncio.sleep(period_s)
        out.append(time.monotonic() - t0 - period_s)
    return out


def loop_misses(
    t_s: NDArray[np.float64], err_s: NDArray[np.float64], ph: Phase, period_s: float
) -> str:
    """Missed-deadline figures of the black-box rows inside a phase's window."""
    inside = (t_s >= ph.t0_s) & (t_s < ph.t1_s)
    n = int(inside.sum())
    if n == 0:
        return "no black-box rows in the window"
    e = err_s[inside]
    missed = int((e > period_s).sum())
    return (
        f"{100 * missed / n:5.2f} % of {n} cycles late by > 1 period; "
        f"{n / ph.wall_s:6.1f} cycles/s of {1 / period_s:.0f}; "
        f"period error p50 {1e3 * np.percentile(e, 50):.3f} ms, "
        f"p99 {1e3 * np.percentile(e, 99):.2f} ms, max {1e3 * e.max():.1f} ms"
    )


def recording_microbench(db_url: str, session_id: str, *, seconds: int) -> str:
    """``encode_chunk`` + one committed insert per second of 1 kHz rows (real rows reused)."""
    db = Database(db_url)
    sid = uuid.UUID(session_id)
    with db.reader() as s:
        stored = s.scalars(select(RecordingChunk).where(RecordingChunk.session_id == sid)).all()
        rows = np.concatenate([decode_chunk(ch.data, ch.n_samples, ch.codec) for ch in stored])
    n = int(NEED_HZ)
    chunk_rows = np.resize(rows, max(n, len(rows)))[:n]
    enc_s: list[float] = []
    ins_s: list[float] = []
    size = 0
    for k in range(seconds):
        t0 = time.perf_counter()
        data = encode_chunk(chunk_rows)
        t1 = time.perf_counter()
        with db.writer() as s:
            s.add(
                RecordingChunk(
                    session_id=sid,
                    seq=1_000_000 + k,
                    n_samples=n,
                    first_cycle=0,
                    t0_monotonic_s=0.0,
                    codec=CODEC_ID,
                    data=data,
                )
            )
        t2 = time.perf_counter()
        enc_s.append(t1 - t0)
        ins_s.append(t2 - t1)
        size += len(data)
    db.dispose()
    per_s = statistics.median(enc_s) + statistics.median(ins_s)
    return (
        f"{seconds} chunks of {n} rows: encode p50 {1e3 * statistics.median(enc_s):.2f} ms, "
        f"insert+commit p50 {1e3 * statistics.median(ins_s):.2f} ms "
        f"(max {1e3 * max(ins_s):.1f} ms), {size / seconds / 1e3:.1f} kB/chunk → "
        f"{n / per_s:,.0f} samples/s on one writer = {n / per_s / NEED_HZ:.0f}× the 1 kHz need"
    )


# ---------------------------------------------------------------------------- report


def _pct_ms(xs: list[float], q: float) -> float:
    return 1e3 * float(np.percentile(np.array(xs), q)) if xs else float("nan")


def _read_csv(text: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    reader = csv.reader(io.StringIO(text))
    header = next(reader)
    it, ie = header.index("t_monotonic_s"), header.index("period_error_s")
    cols = [(float(r[it]), float(r[ie])) for r in reader]
    a = np.array(cols, dtype=np.float64).reshape(-1, 2)
    return a[:, 0], a[:, 1]


async def run(args: argparse.Namespace, data_dir: Path) -> None:
    phases = [Phase("idle", with_ws=False, with_rest=False)]
    if args.breakdown:
        phases += [Phase("ws", with_ws=True, with_rest=False)]
        phases += [Phase("rest", with_ws=False, with_rest=True)]
    phases += [Phase("load", with_ws=True, with_rest=True)]
    # Last (it ends the session): the e-stop with the viewers and the REST clients at work.
    phases += [Phase("estop", with_ws=True, with_rest=True, estop_at_s=1.5, seconds=3.0)]
    with running_service(data_dir, rate_hz=args.rate_hz) as (url, pid):
        await asyncio.sleep(1.0)  # the control process is up: find it after start-up settled
        bench = Bench(url, pid, clients=args.clients, seconds=args.seconds, requests=args.requests)
        bench.rest_rate_hz = args.rest_rate_hz
        async with httpx.AsyncClient(base_url=bench.api, timeout=30) as c:
            await bench.setup(c)
            stop = asyncio.Event()
            hb = asyncio.create_task(bench.heartbeats(c, stop))
            await asyncio.sleep(1.0)  # the prescription ramps in
            for ph in phases:
                await bench.phase(c, ph)
            stop.set()
            await hb
            if bench.estop is None:
                r = await c.post(f"/sessions/{bench.sid}/end", headers=bench.headers)
                if r.is_error and bench.lost is None:
                    r.raise_for_status()
            await asyncio.sleep(1.0)  # the last chunk reaches the database
            r = await c.get(f"/sessions/{bench.sid}/events", headers=bench.headers)
            events = r.raise_for_status().json()
            r = await c.get(f"/sessions/{bench.sid}/recording.csv", headers=bench.headers)
            t_s, err_s = _read_csv(r.raise_for_status().text)
    micro = recording_microbench(
        f"sqlite:///{data_dir / 'rehab.sqlite3'}", bench.sid, seconds=args.micro_chunks
    )
    report(args, bench, phases, t_s, err_s, micro, events)


def report(
    args: argparse.Namespace,
    bench: Bench,
    phases: list[Phase],
    t_s: NDArray[np.float64],
    err_s: NDArray[np.float64],
    micro: str,
    events: list[dict[str, Any]],
) -> None:
    period_s = 1.0 / args.rate_hz
    if bench.lost:
        print(f"\nTHE SESSION WAS LOST {bench.lost} (the figures after that are partial)")
    for ph in (p for p in phases if p.with_rest):
        _report_rest(args, bench, ph)
    for ph in (p for p in phases if p.with_ws):
        _report_ws(ph)
    print("\nCPU share (1.0 = one core):")
    for ph in phases:
        print(
            f"  {ph.name:<5} service {ph.cpu_share('service'):.2f}, control process "
            f"{ph.cpu_share('control'):.2f}, viewers (this process) "
            f"{ph.cpu_share('bench'):.2f}, REST client process {ph.cpu_share('rest clients'):.2f}; "
            f"whole machine busy {ph.cpu_share('machine'):.2f}, stolen by the hypervisor "
            f"{ph.cpu_share('steal'):.2f}"
        )
    print(f"\nRecording (control loop {args.rate_hz:g} Hz; the need is {NEED_HZ:.0f} samples/s):")
    steady = [ph for ph in phases if ph.estop_at_s is None]  # the e-stop ends the recording
    for ph in steady:
        print(f"  {ph.name:<5} persisted {ph.persisted_hz:6.1f} samples/s (recording_samples)")
    print(f"  micro-benchmark: {micro}")
    print(f"\nControl loop missed deadlines (black-box period_error_s > {1e3 * period_s:g} ms):")
    for ph in steady:
        print(f"  {ph.name:<5} {loop_misses(t_s, err_s, ph, period_s)}")
    _report_estop(bench, events)
    print(f"\nload average at the end: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def _report_estop(bench: Bench, events: list[dict[str, Any]]) -> None:
    print(f"\nE-stop with {bench.clients} live viewers and {bench.clients} REST clients at work:")
    if bench.estop is None:
        print("  not sent")
        return
    t_send, answer_s, code = bench.estop
    latched = [
        e
        for e in events
        if e["source"] == "control"
        and e["kind"] == "fault"
        and "e-stop" in e["message"]
        and (e["t_monotonic_s"] or 0.0) >= t_send
    ]
    acted = (
        f"the control process latched it {1e3 * (latched[0]['t_monotonic_s'] - t_send):.1f} ms "
        "after the request was sent"
        if latched
        else "NO e-stop event of the control process in the session's events"
    )
    print(f"  {acted}; the answer ({code}) came after {1e3 * answer_s:.1f} ms")


def _report_rest(args: argparse.Namespace, bench: Bench, ph: Phase) -> None:
    with_ws = f" + {args.clients} live viewers" if ph.with_ws else ""
    mode = (
        f"each paced at {args.rest_rate_hz:g} requests/s, latency from the intended send time"
        if args.rest_rate_hz > 0
        else "closed loop: each sends its next request when the answer came"
    )
    print(f"\nREST, {args.clients} concurrent clients{with_ws} (phase {ph.name}), ms;")
    print(f"  {mode}:")
    print(f"  {'endpoint':<46} {'n':>5} {'p50':>7} {'p99':>7} {'max':>7}")
    every = [x for lat in ph.rest.values() for x in lat]
    for name, lat in [*ph.rest.items(), ("all", every)]:
        shown = name.replace(bench.sid, "{sid}").replace(bench.pid, "{pid}")
        print(
            f"  {shown:<46} {len(lat):>5} {_pct_ms(lat, 50):>7.1f} {_pct_ms(lat, 99):>7.1f} "
            f"{_pct_ms(lat, 100):>7.1f}"
        )
    n = sum(len(v) for v in ph.rest.values())
    print(
        f"  {n} of {4 * args.requests} requests in {ph.rest_busy_s:.1f} s of the "
        f"{ph.wall_s:.1f} s window ({n / max(ph.rest_busy_s, 1e-9):.0f}/s while they ran), "
        f"{ph.rest_errors} errors; target p99 < 50 ms"
    )
    if args.rest_rate_hz == 0 and n:
        # Little's law: each closed-loop client has one request out at a time, so the mean
        # latency is clients / rate, whatever the service does with it.
        rate = n / max(ph.rest_busy_s, 1e-9)
        ratio = _pct_ms(every, 99) / max(_pct_ms(every, 50), 1e-9)
        print(
            f"  closed loop: mean latency = clients / rate = {1e3 * args.clients / rate:.1f} ms; "
            f"with this run's p99/p50 of {ratio:.2f}, p99 < 50 ms needs about "
            f"≥ {args.clients * ratio / 0.050:.0f} requests/s"
        )


def _report_ws(ph: Phase) -> None:
    rates = [w.messages / ph.wall_s for w in ph.ws]
    lat = [x for w in ph.ws for x in w.latencies_s]
    loop_hz = [x for w in ph.ws for x in w.loop_rates_hz]
    rest = " + the REST clients" if ph.with_rest else ""
    print(f"\nWebSocket live stream, {len(ph.ws)} clients{rest} (phase {ph.name}):")
    print(
        f"  delivered rate per client (sent in the window, received ≤ {WS_GRACE_S:g} s after "
        f"it): min {min(rates):.1f} Hz, median {statistics.median(rates):.1f} Hz "
        "(stream 50 Hz; target ≥ 45 Hz each)"
    )
    print(
        f"  latency t_server_s → receipt: p50 {_pct_ms(lat, 50):.1f} ms, p95 "
        f"{_pct_ms(lat, 95):.1f} ms, max {_pct_ms(lat, 100):.1f} ms; "
        f"sequence gaps {sum(w.seq_gaps for w in ph.ws)}"
    )
    lag = ph.client_loop_lag_s
    print(
        f"  the clients' own event-loop lag: p50 {_pct_ms(lag, 50):.1f} ms, p95 "
        f"{_pct_ms(lag, 95):.1f} ms, max {_pct_ms(lag, 100):.1f} ms"
    )
    if loop_hz:
        print(
            f"  loop_rate_hz in the messages: min {min(loop_hz):.0f}, median "
            f"{statistics.median(loop_hz):.0f}"
        )


def python_speed_ms() -> float:
    """A fixed pure-Python workload's time (ms, the best of 5): this machine's speed at the
    moment. The 2-vCPU target's speed drifts by a fifth from one minute to the next (a shared
    host), with no stolen time counted; compare runs by this figure."""
    best = math.inf
    for _ in range(5):
        t0 = time.perf_counter()
        sum(i * i for i in range(200_000))
        best = min(best, time.perf_counter() - t0)
    return best * 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="per phase (2 ... 120)")
    ap.add_argument("--clients", type=int, default=20, help="WebSocket and REST clients")
    ap.add_argument(
        "--requests",
        type=int,
        default=5000,
        help="at most this many REST requests per endpoint (the phase's end stops them first)",
    )
    ap.add_argument(
        "--rest-rate-hz",
        type=float,
        default=0.0,
        help="requests per second per REST client; 0 (default): closed loop, each client "
        "sends its next request as soon as the answer came",
    )
    ap.add_argument("--rate-hz", type=float, default=500.0, help="control loop rate (≤ 1000)")
    ap.add_argument("--micro-chunks", type=int, default=30, help="chunks in the micro-benchmark")
    ap.add_argument(
        "--breakdown",
        action="store_true",
        help="also a viewers-only and a REST-only phase (which load costs the loop what)",
    )
    args = ap.parse_args()
    args.seconds = min(max(args.seconds, 2.0), 120.0)
    args.clients = min(max(args.clients, 1), 200)
    print("service benchmark (loopback; the clients share the machine with the service)")
    print(f"  machine: {platform.platform()}, {platform.processor() or platform.machine()}")
    print(f"  python {platform.python_version()}, os.cpu_count() = {os.cpu_count()}")
    print(f"  load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    with contextlib.suppress(OSError, subprocess.SubprocessError):
        up = subprocess.run(["uptime"], capture_output=True, text=True, timeout=5).stdout
        print(f"  uptime: {up.strip()}")
    print(
        f"  {args.seconds:g} s idle, then {args.seconds:g} s with {args.clients} WebSocket "
        f"viewers + {args.clients} REST clients ({args.requests} requests per endpoint at "
        f"most); control loop {args.rate_hz:g} Hz"
    )
    print(f"  a fixed Python workload (python_speed_ms): {python_speed_ms():.1f} ms at the start")
    with tempfile.TemporaryDirectory(prefix="rehab-bench-") as tmp:
        asyncio.run(run(args, Path(tmp)))
    print(f"\n  the same workload: {python_speed_ms():.1f} ms at the end (lower is faster)")


if __name__ == "__main__":
    main()
