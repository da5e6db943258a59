"""How fast the service notices a dead control process and replaces it (starts and stops its
own service: ``python -m backend`` with the simulated arm in a temporary data folder).

Each round runs a simulated session (calibrated, armed, running), then ``kill -9`` of the
control process, and prints, from the kill (one monotonic clock, this process):

* **health degraded**: ``/api/health`` first answers 503 (polled every ~5 ms);
* **stream stale**: the session's live stream first carries ``robot.stale`` (50 Hz stream);
* **session aborted**: ``GET /api/sessions/{id}`` first says ``aborted`` (polled every ~10 ms);
* **new process ready**: ``/api/health`` answers 200 again, a new control process running.
  This includes the restart back-off (``--delay-s``, default 1 s, the service's default) and
  the new process's start-up (spawn, imports, the simulated arm).

Polling adds up to its period to each figure. Between rounds the service is left to run
``--stable-s`` so that each kill is a first failure (the back-off starts again).

Run: ``.venv/bin/python benchmarks/supervision.py [--rounds 5] [--delay-s 1]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
from websockets.sync.client import connect

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository: tests.*
sys.path.insert(0, str(Path(__file__).resolve().parent))
from service import python_speed_ms  # the sibling benchmark (a script, not a package)

from backend.gate.app import PROCESS_NAME
from tests.live_service import free_port
from tests.processes import children

ROOT = Path(__file__).resolve().parents[1]
ADMIN_PASSWORD = "admin-password-for-benchmarks"
PASSWORD = "therapist-password-1"
PRESCRIPTION = {
    "q_rad": [0.5235987755982988, 0.5235987755982988],
    "kx_n_per_m": 800.0,
    "ky_n_per_m": 800.0,
    "displacement_m": [0.0, 0.02],
    "method": "hybrid",
    "activate": True,
}


def _control_pid(service_pid: int) -> int | None:
    for pid in children(service_pid):
        try:
            spawned = b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
            if spawned and Path(f"/proc/{pid}/comm").read_bytes().strip() != PROCESS_NAME:
                return pid  # (the other spawned child is the e-stop gate)
        except OSError:
            continue
    return None


class Round:
    """The first moments (monotonic s) each thing was seen after the kill."""

    def __init__(self) -> None:
        self.t_kill = 0.0
        self.degraded: float | None = None
        self.stale: float | None = None
        self.aborted: float | None = None
        self.ready: float | None = None
        self.done = threading.Event()


def _watch_health(url: str, r: Round) -> None:
    with httpx.Client(timeout=5) as c:
        while not r.done.is_set():
            code = c.get(f"{url}/api/health").status_code
            now = time.monotonic()
            if r.t_kill and code == 503 and r.degraded is None:
                r.degraded = now
            if r.degraded is not None and code == 200:
                r.ready = now
                return
            time.sleep(0.005)


def _watch_stream(url: str, sid: str, headers: dict[str, str], r: Round) -> None:
    with connect(
        f"ws{url[4:]}/api/sessions/{sid}/live", additional_headers=headers, open_timeout=30
    ) as ws:
        while not r.done.is_set():
            m = json.loads(ws.recv(timeout=30))
            if r.t_kill and m["robot"] is not None and m["robot"].get("stale"):
                r.stale = time.monotonic()
                return


def _watch_session(url: str, sid: str, headers: dict[str, str], r: Round) -> None:
    with httpx.Client(timeout=5, headers=headers) as c:
        while not r.done.is_set():
            state = c.get(f"{url}/api/sessions/{sid}").json()["state"]
            if r.t_kill and state == "aborted":
                r.aborted = time.monotonic()
                return
            time.sleep(0.01)


def _round(url: str, service_pid: int, h: dict[str, str], patient: str, rx: str) -> Round:
    with httpx.Client(base_url=url, timeout=30, headers=h) as c:
        sid = c.post(f"/api/patients/{patient}/sessions", json={"prescription_id": rx}).json()["id"]
        for action in ("calibrate", "recover", "arm", "start"):
            res = c.post(f"/api/sessions/{sid}/{action}")
            res.raise_for_status()
        victim = _control_pid(service_pid)
        if victim is None:
            raise RuntimeError("no control process found")
        r = Round()
        threads = [
            threading.Thread(target=_watch_health, args=(url, r), daemon=True),
            threading.Thread(target=_watch_stream, args=(url, sid, h, r), daemon=True),
            threading.Thread(target=_watch_session, args=(url, sid, h, r), daemon=True),
        ]
        for t in threads:
            t.start()
        time.sleep(1.0)  # the watchers connected, the session running
        r.t_kill = time.monotonic()
        os.kill(victim, signal.SIGKILL)
        for t in threads:
            t.join(60)
        r.done.set()
        return r


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--delay-s", type=float, default=1.0, help="the first restart back-off")
    ap.add_argument("--stable-s", type=float, default=3.0, help="a stable run resets it")
    args = ap.parse_args()
    print(f"  a fixed Python workload (python_speed_ms): {python_speed_ms():.1f} ms at the start")
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        env = {
            **os.environ,
            "REHAB_PORT": str(port),
            "REHAB_GATE_PORT": str(free_port()),
            "REHAB_DATA_DIR": tmp,
            "REHAB_ADMIN_PASSWORD": ADMIN_PASSWORD,
            "REHAB_SIM_TOLERATE_STALLS": "true",
            "REHAB_CONTROL_RESTART_DELAY_S": str(args.delay_s),
            "REHAB_CONTROL_STABLE_S": str(args.stable_s),
        }
        log = open(Path(tmp) / "service.log", "wb")  # noqa: SIM115
        proc = subprocess.Popen(
            [sys.executable, "-m", "backend"],
            env=env,
            cwd=ROOT,
            stdout=log,
            stderr=log,
            start_new_session=True,
        )
        try:
            _run(url, proc.pid, args)
        finally:
            proc.terminate()
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            log.close()
    print(f"  the same workload: {python_speed_ms():.1f} ms at the end (lower is faster)")


def _run(url: str, pid: int, args: Any) -> None:
    deadline = time.monotonic() + 90
    while True:
        try:
            if httpx.get(f"{url}/api/health", timeout=2).status_code == 200:
                break
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError("the service did not start")
        time.sleep(0.2)
    with httpx.Client(base_url=url, timeout=30) as c:
        tok = c.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
        ah = {"Authorization": f"Bearer {tok.json()['access_token']}"}
        c.post(
            "/api/users",
            json={"username": "ther", "password": PASSWORD, "role": "therapist"},
            headers=ah,
        ).raise_for_status()
        t = c.post("/api/auth/token", data={"username": "ther", "password": PASSWORD}).json()
        h = {"Authorization": f"Bearer {t['access_token']}"}
        patient = c.post("/api/patients", json={"affected_side": "left"}, headers=h).json()["id"]
        rx = c.post(f"/api/patients/{patient}/prescriptions", json=PRESCRIPTION, headers=h)
        rx.raise_for_status()
    figures: dict[str, list[float]] = {
        "health degraded": [],
        "stream stale": [],
        "session aborted": [],
        "new process ready": [],
    }
    for i in range(args.rounds):
        r = _round(url, pid, h, patient, rx.json()["id"])
        for name, t in (
            ("health degraded", r.degraded),
            ("stream stale", r.stale),
            ("session aborted", r.aborted),
            ("new process ready", r.ready),
        ):
            if t is not None:
                figures[name].append((t - r.t_kill) * 1e3)
        print(
            f"  round {i + 1}: "
            + ", ".join(f"{k} {v[-1]:.0f} ms" for k, v in figures.items() if v),
            flush=True,
        )
        time.sleep(args.stable_s + 0.5)  # the next kill is a first failure again
    print(f"kill -9 of the control process → (ms, {args.rounds} rounds, back-off {args.delay_s} s)")
    for name, v in figures.items():
        if v:
            print(
                f"  {name:18s} median {statistics.median(v):6.0f}  max {max(v):6.0f}"
                f"  ({len(v)} of {args.rounds} seen)"
            )


if __name__ == "__main__":
    main()
