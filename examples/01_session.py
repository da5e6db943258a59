"""Log in, create a patient, save a prescription, run a short simulated session and download
its recording (httpx). Start the service first: ``./scripts/run``.

    .venv/bin/python examples/01_session.py --user t.smith --password '...' [--url URL]
"""

from __future__ import annotations

import argparse
import time

import httpx


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", default="http://127.0.0.1:8000")
    ap.add_argument("--user", required=True, help="a therapist account")
    ap.add_argument("--password", required=True)
    ap.add_argument("--seconds", type=float, default=3.0, help="how long to run")
    ap.add_argument("--out", default="session.csv")
    a = ap.parse_args()
    c = httpx.Client(base_url=a.url + "/api", timeout=30)
    tok = c.post("/auth/token", data={"username": a.user, "password": a.password})
    tok.raise_for_status()
    c.headers["Authorization"] = f"Bearer {tok.json()['access_token']}"
    patient = c.post("/patients", json={"affected_side": "left"}).raise_for_status().json()
    rx = (
        c.post(
            f"/patients/{patient['id']}/prescriptions",
            json={
                "q_rad": [0.5236, 0.5236],
                "kx_n_per_m": 800.0,
                "ky_n_per_m": 800.0,
                "displacement_m": [0.0, 0.02],
                "method": "hybrid",
                "activate": True,
            },
        )
        .raise_for_status()
        .json()
    )
    print(f"patient {patient['code']}: prescription v{rx['version']} feasible={rx['feasible']}")
    sid = (
        c.post(f"/patients/{patient['id']}/sessions", json={"prescription_id": rx["id"]})
        .raise_for_status()
        .json()["id"]
    )
    for action in ("calibrate", "recover", "arm", "start"):
        r = c.post(f"/sessions/{sid}/{action}")
        if r.status_code != 200:
            raise SystemExit(f"{action}: {r.status_code} {r.json()['detail']}")
        print(f"{action}: {r.json()['state']}")
    t_end = time.monotonic() + a.seconds
    while time.monotonic() < t_end:
        c.post(f"/sessions/{sid}/heartbeat").raise_for_status()
        time.sleep(0.5)
    print("end:", c.post(f"/sessions/{sid}/end").raise_for_status().json()["state"])
    with c.stream("GET", f"/sessions/{sid}/recording.csv") as r, open(a.out, "w") as f:
        r.raise_for_status()
        n = 0
        for text in r.iter_text():
            f.write(text)
            n += text.count("\n")
    print(f"recording: {n - 1} control cycles in {a.out}")


if __name__ == "__main__":
    main()
