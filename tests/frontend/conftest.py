"""A real service on the simulated arm, and Debian's headless Chromium driven by Playwright."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts" / "dashboard"
ADMIN_PASSWORD = "admin-password-for-tests"
THERAPIST = ("therapist1", "therapist-password-1")


@dataclass(frozen=True)
class LiveService:
    base_url: str
    therapist: tuple[str, str]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="session")
def chromium_path() -> str:
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI") == "true":
            pytest.fail("Chromium is missing in CI: .ci/run must install Debian's chromium")
        pytest.skip("Debian's chromium is not installed (apt-get install -y chromium)")
    return CHROMIUM


@pytest.fixture(scope="session")
def live_service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveService]:
    """``python -m backend`` (the README's run command's process) on a free loopback port."""
    port = _free_port()
    data = tmp_path_factory.mktemp("service-data")
    env = {
        **os.environ,
        "REHAB_PORT": str(port),
        "REHAB_DATA_DIR": str(data),
        "REHAB_ADMIN_PASSWORD": ADMIN_PASSWORD,
        "REHAB_SIM_TOLERATE_STALLS": "true",
        "REHAB_ARGON2_MEMORY_KIB": "8192",
        "REHAB_ARGON2_TIME_COST": "1",
    }
    log = (data / "service.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, "-m", "backend"], env=env, stdout=log, stderr=subprocess.STDOUT
    )
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 90
        while True:
            try:
                if httpx.get(f"{base}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if proc.poll() is not None or time.monotonic() > deadline:
                log.flush()
                pytest.fail("the service did not start:\n" + (data / "service.log").read_text())
            time.sleep(0.3)
        with httpx.Client(base_url=base, timeout=30) as c:
            r = c.post("/api/auth/token", data={"username": "admin", "password": ADMIN_PASSWORD})
            r.raise_for_status()
            r = c.post(
                "/api/users",
                json={"username": THERAPIST[0], "password": THERAPIST[1], "role": "therapist"},
            )
            r.raise_for_status()
        yield LiveService(base_url=base, therapist=THERAPIST)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        if os.environ.get("REHAB_KEEP_SERVICE_LOG"):
            shutil.copy(data / "service.log", ARTIFACTS / "service.log")
