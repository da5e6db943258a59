"""The researchers' command-line tool, run as a real subprocess."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from backend.cli import main


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "backend.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_map_prints_a_table() -> None:
    r = _run("map", "--q-deg", "30", "30", "--kx", "1500", "--ky", "1500", "--d-mm", "0", "30")
    assert r.returncode == 0, r.stderr
    assert "k_theta1 / k_theta2   107.25 / 77.05 N·m/rad" in r.stdout
    assert "feasible              yes" in r.stdout


def test_map_json_matches_the_api_schema() -> None:
    r = _run(
        "map", "--q-deg", "0", "0", "--kx", "3000", "--ky", "3000", "--method", "secant", "--json"
    )
    assert r.returncode == 0, r.stderr
    body = json.loads(r.stdout)
    assert body["method"] == "secant"
    assert body["feasible"] is False
    assert body["violations"][0]["limit"] == "joint_stiffness_negative"


def test_bad_input_exits_2_with_a_message(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["map", "--q-deg", "0", "0", "--kx", "-1", "--ky", "10"]) == 2
    assert "k_x and k_y must be positive" in capsys.readouterr().err


def test_maps_writes_the_four_figures(tmp_path: Path) -> None:
    r = _run("maps", "--step-deg", "4", "--out", str(tmp_path), "--method", "paper")
    assert r.returncode == 0, r.stderr
    files = sorted(p.name for p in tmp_path.glob("*.png"))
    assert files == [
        "fig2_paper_x_ktheta1.png",
        "fig3_paper_x_ktheta2.png",
        "fig4_paper_y_ktheta1.png",
        "fig5_paper_y_ktheta2.png",
    ]
    assert all((tmp_path / f).stat().st_size > 10_000 for f in files)
    assert "chunk" in r.stderr  # the progress bar
