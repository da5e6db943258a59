"""The mapper REST API: answers, and a 422 with a message for every kind of bad input."""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from backend.app.main import create_app
from tests.backend.app.conftest import make_settings

GOOD = {
    "q_rad": [math.radians(30), math.radians(30)],
    "kx_n_per_m": 1500.0,
    "ky_n_per_m": 1500.0,
    "kxy_n_per_m": 0.0,
    "displacement_m": [0.0, 0.03],
    "method": "paper",
}


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with TestClient(create_app(make_settings(tmp_path))) as c:
        yield c


def test_health(client: TestClient) -> None:
    assert client.get("/api/health").json()["status"] == "ok"


def test_map_answers_every_documented_field(client: TestClient) -> None:
    r = client.post("/api/stiffness/map", json=GOOD)
    assert r.status_code == 200
    body = r.json()
    assert len(body["k_theta_nm_per_rad"]) == 2
    assert all(v > 0 for v in body["k_theta_nm_per_rad"])
    assert len(body["delta_q_rad"]) == 2
    assert len(body["kq_nm_per_rad"]) == 2
    assert len(body["kq_nm_per_rad"][0]) == 2
    assert len(body["achieved_k_n_per_m"]) == 2
    assert set(body["ellipse"]) == {"requested", "achieved"}
    prof = body["force_profile"]
    assert len(prof["s_m"]) == 31
    assert prof["k_minus_n_per_m"] < prof["k_plus_n_per_m"]
    assert body["feasible"] is True
    assert body["violations"] == []


def test_map_accepts_an_ellipse_and_reports_violations(client: TestClient) -> None:
    body = {k: v for k, v in GOOD.items() if not k.startswith("k")}
    body["ellipse"] = {"k_major_n_per_m": 4000.0, "k_minor_n_per_m": 500.0, "angle_rad": 0.5}
    body["kd_nms_per_rad"] = [9.0, 1.0]
    r = client.post("/api/stiffness/map", json=body)
    assert r.status_code == 200
    out = r.json()
    assert out["ellipse"]["requested"]["k_major_n_per_m"] == pytest.approx(4000.0)
    assert out["feasible"] is False
    (kd,) = [v for v in out["violations"] if v["limit"] == "damping_max"]
    assert kd == {
        "limit": "damping_max",
        "joint": 1,
        "value": 9.0,
        "bound": 5.0,
        "unit": "N·m·s/rad",
        "message": kd["message"],
    }


def test_a_still_joint_is_reported_not_divided_by_zero(client: TestClient) -> None:
    """d is the chord of a pure joint-2 motion, so the predicted motion leaves joint 1 still."""
    import numpy as np

    from hardware.arm import DEFAULT_GEOMETRY, forward_kinematics

    q0 = np.radians([30.0, 30.0])
    d = forward_kinematics(DEFAULT_GEOMETRY, q0 + np.array([0.0, 0.1])) - forward_kinematics(
        DEFAULT_GEOMETRY, q0
    )
    r = client.post(
        "/api/stiffness/map", json={**GOOD, "displacement_m": d.tolist(), "method": "paper"}
    )
    assert r.status_code == 200
    body = r.json()
    assert body["feasible"] is False
    motion = [v for v in body["violations"] if v["limit"] == "joint_motion"]
    assert [v["joint"] for v in motion] == [1]
    assert "ill-conditioned" in motion[0]["message"]


@pytest.mark.parametrize(
    ("patch", "fragment"),
    [
        ({"kx_n_per_m": True}, "valid number"),
        ({"kx_n_per_m": "1500"}, "valid number"),
        ({"kx_n_per_m": -5.0}, "greater than 0"),
        ({"kxy_n_per_m": 2000.0}, "not positive definite"),
        ({"q_rad": [0.1]}, "at least 2"),
        ({"q_rad": [0.1, 0.2, 0.3]}, "at most 2"),
        ({"displacement_m": [0.6, 0.0]}, "outside the workspace"),
        ({"displacement_m": [0.0, 0.0]}, "must not be zero"),
        ({"q_rad": [math.pi / 2, 0.0]}, "singular"),
        ({"method": "magic"}, "'paper', 'secant' or 'hybrid'"),
        (
            {"ellipse": {"k_major_n_per_m": 1.0, "k_minor_n_per_m": 1.0, "angle_rad": 0.0}},
            "not both",
        ),
        ({"kx_n_per_m": None}, "required"),
        ({"unexpected": 1}, "Extra inputs"),
    ],
)
def test_bad_input_is_422_with_a_message(
    client: TestClient, patch: dict[str, object], fragment: str
) -> None:
    r = client.post("/api/stiffness/map", json={**GOOD, **patch})
    assert r.status_code == 422, r.text
    assert fragment in r.text


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_are_422(client: TestClient, literal: str) -> None:
    raw = (
        '{"q_rad": [0.5, 0.5], "kx_n_per_m": ' + literal + ', "ky_n_per_m": 1000, '
        '"displacement_m": [0, 0.03]}'
    )
    r = client.post("/api/stiffness/map", content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert "finite" in r.text


def test_maps(client: TestClient) -> None:
    r = client.post(
        "/api/stiffness/maps", json={"method": "hybrid", "axis": "y", "step_rad": math.radians(5)}
    )
    assert r.status_code == 200
    body = r.json()
    n1, n2 = len(body["theta1_rad"]), len(body["theta2_rad"])
    assert n1 == n2 == 25
    assert len(body["ratio_theta1_m2_per_rad"]) == n1
    assert len(body["singular"][0]) == n2
    assert any(any(row) for row in body["singular"])
    assert any(v is None for row in body["ratio_theta1_m2_per_rad"] for v in row)


def test_maps_grid_is_bounded(client: TestClient) -> None:
    r = client.post("/api/stiffness/maps", json={"step_rad": math.radians(0.1)})
    assert r.status_code == 422
    assert "more than the 40000" in r.text


def test_docs_are_served_offline(client: TestClient) -> None:
    page = client.get("/docs")
    assert page.status_code == 200
    assert "swagger-ui-bundle.js" in page.text
    assert "http" not in page.text.split("swagger-ui-bundle.js")[0].rsplit('"', 1)[-1]
    js = client.get("/static-offline-docs/swagger-ui-bundle.js")
    assert js.status_code == 200
    assert len(js.content) > 100_000
    spec = client.get("/openapi.json").json()
    assert {"/api/health", "/api/stiffness/map", "/api/stiffness/maps"} <= set(spec["paths"])
    assert "422" in spec["paths"]["/api/stiffness/map"]["post"]["responses"]
