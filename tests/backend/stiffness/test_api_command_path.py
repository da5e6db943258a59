"""The mapper API reports the command path: per amplitude, the floor, the envelope."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app.main import create_app
from tests.backend.app.conftest import make_settings

HYBRID = {
    "q_rad": [math.radians(40), math.radians(10)],
    "kx_n_per_m": 1500.0,
    "ky_n_per_m": 900.0,
    "displacement_m": [0.0, 0.03],
    "method": "hybrid",
}


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(make_settings(tmp_path))) as c:
        yield c


def test_hybrid_reports_honest_accuracy_per_amplitude_and_its_envelope(client: TestClient) -> None:
    r = client.post("/api/stiffness/map", json=HYBRID)
    assert r.status_code == 200, r.text
    body = r.json()
    amps = [a["amplitude_m"] for a in body["by_amplitude"]]
    assert amps == pytest.approx([0.002, 0.01, 0.03])
    # the headline values are the command path's: not zero (the law alone is exact)
    assert body["ideal_worst_error"] == pytest.approx(0.0, abs=1e-12)
    assert body["worst_error"] > 0.0
    assert body["worst_error"] == max(a["worst_error"] for a in body["by_amplitude"])
    small, large = body["by_amplitude"][0], body["by_amplitude"][1]
    assert small["worst_error"] > large["worst_error"]  # quantisation shows most when small
    for a in body["by_amplitude"]:
        assert 0.0 < a["worst_error"] <= 1.5 * a["quantisation_floor"]
        assert a["achieved"]["k_major_n_per_m"] > 0
    env = body["envelope"]
    assert env["envelope_m"] == pytest.approx(0.03)
    assert env["shape"] == "all_directions"
    assert len(env["tau_ff_nm"]) == 2
    assert env["force_n"] > 0
    assert body["host_delay_s"] == pytest.approx(1.5 / 500.0)  # the settings' control rate


def test_a_declared_envelope_is_checked_and_bad_ones_are_refused(client: TestClient) -> None:
    wide = client.post("/api/stiffness/map", json={**HYBRID, "envelope_m": 0.06}).json()
    assert wide["envelope"]["envelope_m"] == pytest.approx(0.06)
    assert not wide["feasible"]
    assert any("60 mm" in v["message"] for v in wide["violations"])
    line = client.post(
        "/api/stiffness/map", json={**HYBRID, "envelope_shape": "predicted_line"}
    ).json()
    assert line["envelope"]["shape"] == "predicted_line"
    for bad in (-0.01, 0.0, 1.0, "far"):
        r = client.post("/api/stiffness/map", json={**HYBRID, "envelope_m": bad})
        assert r.status_code == 422
