"""``examples/01_session.py`` against the real service (``python -m backend`` on a free
127.0.0.1 port, simulated arm, temporary data folder): it exits 0 and the recording it
downloads is a CSV with the black-box header and every stored control cycle."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.app.recording import csv_header
from tests.backend.app.conftest import PASSWORD
from tests.live_service import running_service

ROOT = Path(__file__).resolve().parents[3]
EXAMPLE = ROOT / "examples" / "01_session.py"
THERAPIST = "t.example"


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The service's base URL, with a therapist account ``THERAPIST`` / ``PASSWORD``."""
    tmp = tmp_path_factory.mktemp("service")
    with running_service(tmp, users=[(THERAPIST, PASSWORD, "therapist")]) as url:
        yield url


def _run_example(url: str, password: str, out: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "REHAB_URL": url, "REHAB_USER": THERAPIST, "REHAB_PASSWORD": password}
    return subprocess.run(
        [sys.executable, str(EXAMPLE), "--seconds", "2", "--out", str(out)],
        env=env,
        cwd=out.parent,
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_example_runs_a_session_and_downloads_its_recording(service: str, tmp_path: Path) -> None:
    out = tmp_path / "session.csv"
    done = _run_example(service, PASSWORD, out)
    assert done.returncode == 0, f"stdout:\n{done.stdout}\nstderr:\n{done.stderr}"
    assert "end: ended" in done.stdout

    with open(out, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    assert header == csv_header().strip().split(",")
    assert "period_error_s" in header
    assert len(body) > 100  # about two seconds of control cycles (500 Hz nominal)
    assert all(len(r) == len(header) for r in body)
    cycles = [int(r[header.index("cycle")]) for r in body]
    assert cycles == list(range(cycles[0], cycles[0] + len(cycles)))  # no cycle lost
    assert f"recording: {len(body)} control cycles ({len(body)} stored)" in done.stdout


def test_example_reports_a_refused_login_clearly(service: str, tmp_path: Path) -> None:
    done = _run_example(service, "not-the-password", tmp_path / "never.csv")
    assert done.returncode != 0
    assert "POST /auth/token: HTTP 401" in done.stderr
    assert not (tmp_path / "never.csv").exists()
