"""Log in, create a patient, save a prescription, run a short simulated session and download
its recording (httpx). Start the service first: ``./scripts/run``.

    .venv/bin/python examples/01_session.py --user t.smith [--url URL] [--seconds 3]

The password is read from ``REHAB_PASSWORD`` (or ``--password``; a command line is visible to
other users of the machine); ``REHAB_URL`` and ``REHAB_USER`` give the other defaults. Every
wait has a deadline; any refusal stops the script with the service's own message.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import httpx

PRESCRIPTION = {
    "q_rad": [0.5236, 0.5236],  # reference pose, rad
    "kx_n_per_m": 800.0,
    "ky_n_per_m": 800.0,
    "displacement_m": [0.0, 0.02],  # the displacement the patient is expected to make
    "method": "hybrid",
    "activate": True,
}


def call(c: httpx.Client, method: str, path: str, **kw: Any) -> Any:
    """The JSON answer of one request; a refusal ends the script with its reason."""
    r = c.request(method, path, **kw)
    if r.is_error:
        try:
            detail = r.json().get("detail", r.text)
        except ValueError:
            detail = r.text
        raise SystemExit(f"{method} {path}: HTTP {r.status_code}: {detail}")
    return r.json()


def wait_for_service(c: httpx.Client, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if c.get("/health").status_code == 200:
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise SystemExit(f"no service at {c.base_url} after {timeout_s:.0f} s")
        time.sleep(0.5)


def run_session(c: httpx.Client, sid: str, seconds: float) -> None:
    """Run the session for ``seconds``, renewing the control lease and pushing the arm."""
    for action in ("calibrate", "recover", "arm", "start"):  # recover: acknowledge old faults
        print(f"{action}: {call(c, 'POST', f'/sessions/{sid}/{action}')['state']}")
    t0 = time.monotonic()
    pushed = False
    while (t := time.monotonic() - t0) < seconds:
        call(c, "POST", f"/sessions/{sid}/heartbeat")  # the lease runs out without these
        if not pushed and t > seconds / 2:  # the virtual patient's hand pushes 5 N along +y
            call(c, "POST", f"/sessions/{sid}/external-force", json={"f_n": [0.0, 5.0]})
            pushed = True
        time.sleep(0.5)
    print(f"end: {call(c, 'POST', f'/sessions/{sid}/end')['state']}")


def wait_for_recording(c: httpx.Client, sid: str, timeout_s: float) -> int:
    """The recorded samples, once the last chunk is stored (the count stops changing)."""
    deadline = time.monotonic() + timeout_s
    last = -1
    while True:
        n = int(call(c, "GET", f"/sessions/{sid}")["recording_samples"])
        if n == last and n > 0:
            return n
        if time.monotonic() > deadline:
            raise SystemExit(f"the recording of session {sid} is not complete ({n} samples)")
        last = n
        time.sleep(0.3)


def main() -> None:
    env = os.environ.get
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--url", default=env("REHAB_URL", "http://127.0.0.1:8000"))
    ap.add_argument("--user", default=env("REHAB_USER"), help="a therapist account")
    ap.add_argument("--password", default=env("REHAB_PASSWORD"))
    ap.add_argument("--seconds", type=float, default=3.0, help="how long to run")
    ap.add_argument("--out", default="session.csv")
    a = ap.parse_args()
    if not a.user or not a.password:
        ap.error("give --user and the password (REHAB_PASSWORD)")

    with httpx.Client(base_url=a.url.rstrip("/") + "/api", timeout=30) as c:
        wait_for_service(c, timeout_s=30)
        # A password log-in (not an API token): only a therapist's password may arm the robot.
        tok = call(c, "POST", "/auth/token", data={"username": a.user, "password": a.password})
        c.headers["Authorization"] = f"Bearer {tok['access_token']}"

        patient = call(c, "POST", "/patients", json={"affected_side": "left"})
        rx = call(c, "POST", f"/patients/{patient['id']}/prescriptions", json=PRESCRIPTION)
        print(f"patient {patient['code']}: prescription v{rx['version']} feasible={rx['feasible']}")
        body = {"prescription_id": rx["id"]}
        sid = call(c, "POST", f"/patients/{patient['id']}/sessions", json=body)["id"]

        run_session(c, sid, a.seconds)
        n_samples = wait_for_recording(c, sid, timeout_s=15)
        with c.stream("GET", f"/sessions/{sid}/recording.csv") as r, open(a.out, "w") as f:
            if r.is_error:
                raise SystemExit(f"recording.csv: HTTP {r.status_code}: {r.read().decode()}")
            lines = 0
            for text in r.iter_text():
                f.write(text)
                lines += text.count("\n")
    print(f"recording: {lines - 1} control cycles ({n_samples} stored) in {a.out}")


if __name__ == "__main__":
    main()
