"""Bounded requests (issue 15, finding 1-2): a body over the limit is refused with 413 before
parsing, also without Content-Length; a 422 echoes only a short preview of the input; deeply
nested JSON is a 422, not a 500; an e-stop is answered while a 10 MB body is refused."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from pathlib import Path

import httpx
from fastapi.testclient import TestClient

from backend.app.errors import MAX_INPUT_PREVIEW_CHARS
from backend.app.main import create_app
from tests.backend.app.conftest import make_settings
from tests.live_service import running_service

MAP = "/api/stiffness/map"


def _big_map_body(n: int) -> bytes:
    return json.dumps({"q_rad": [0.5] * n, "kx_n_per_m": 1500, "ky_n_per_m": 1500}).encode()


def test_body_over_the_limit_is_413_with_the_limit(client: TestClient) -> None:
    body = _big_map_body(100_000)  # ~500 KB
    r = client.post(MAP, content=body, headers={"content-type": "application/json"})
    assert r.status_code == 413, r.text[:200]
    assert "at most 65536 bytes" in r.json()["detail"]


def test_chunked_body_without_length_is_413(client: TestClient) -> None:
    def chunks() -> Iterator[bytes]:
        body = _big_map_body(100_000)
        for i in range(0, len(body), 8192):
            yield body[i : i + 8192]

    r = client.post(MAP, content=chunks(), headers={"content-type": "application/json"})
    assert "content-length" not in {k.lower() for k in r.request.headers}
    assert r.status_code == 413, r.text[:200]


def test_body_limit_is_a_setting(tmp_path: Path) -> None:
    body = _big_map_body(20_000)  # ~100 KB: over the default, under 1 MiB
    with TestClient(create_app(make_settings(tmp_path, max_body_bytes=1 << 20))) as c:
        r = c.post(MAP, content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422  # parsed: q_rad must hold two numbers
    assert "q_rad" in json.dumps(r.json()["detail"])


def test_login_form_is_bounded_too(client: TestClient) -> None:
    r = client.post("/api/auth/token", data={"username": "admin", "password": "x" * 200_000})
    assert r.status_code == 413


def test_422_echoes_only_a_short_preview(client: TestClient) -> None:
    body = _big_map_body(6_000)  # ~30 KB, under the limit
    r = client.post(MAP, content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422
    assert len(r.content) < 2_000, len(r.content)
    (err,) = [e for e in r.json()["detail"] if e["loc"][-1] == "q_rad"]
    assert isinstance(err["input"], str)
    assert len(err["input"]) <= MAX_INPUT_PREVIEW_CHARS
    assert err["input"].startswith("[0.5, 0.5")


def test_long_string_input_is_cut(client: TestClient) -> None:
    r = client.post(MAP, json={"q_rad": "y" * 50_000, "kx_n_per_m": 1, "ky_n_per_m": 1})
    assert r.status_code == 422
    (err,) = [e for e in r.json()["detail"] if e["loc"][-1] == "q_rad"]
    assert len(err["input"]) == MAX_INPUT_PREVIEW_CHARS
    assert err["input"].endswith("…")


def test_non_finite_input_is_still_a_422(client: TestClient) -> None:
    r = client.post(
        MAP,
        content=b'{"q_rad": [NaN, Infinity], "kx_n_per_m": 1500, "ky_n_per_m": 1500}',
        headers={"content-type": "application/json"},
    )
    assert r.status_code == 422
    inputs = [e["input"] for e in r.json()["detail"]]
    assert inputs == ["nan", "inf"]


def test_deeply_nested_json_is_a_422_not_a_500(client: TestClient) -> None:
    for depth in (100, 490, 700, 900, 5_000, 30_000):
        body = '{"q_rad": ' + "[" * depth + "]" * depth + ', "kx_n_per_m": 1, "ky_n_per_m": 1}'
        r = client.post(MAP, content=body, headers={"content-type": "application/json"})
        assert r.status_code == 422, (depth, r.status_code, r.text[:300])
        assert len(r.content) < 4_000


def test_estop_is_answered_while_a_10_mb_body_is_refused(tmp_path: Path) -> None:
    """The therapist's e-stop during an anonymous 10 MB request: the upload is refused (413, or
    the connection closed after it) and the e-stop gets its 200, each before a generous
    deadline (no timing of the machine)."""
    users = [("ther", "a-long-test-password", "therapist")]
    with running_service(tmp_path, users=users) as url, httpx.Client(base_url=url) as c:
        r = c.post("/api/auth/token", data={"username": "ther", "password": users[0][1]})
        h = {"Authorization": f"Bearer {r.json()['access_token']}"}
        results: dict[str, int] = {}
        big = _big_map_body(2_000_000)  # ~10 MB, 2 million numbers
        assert len(big) > 10_000_000

        def flood() -> None:
            with httpx.Client(base_url=url, timeout=60) as f:
                try:
                    rr = f.post(MAP, content=big, headers={"content-type": "application/json"})
                    results["big"] = rr.status_code
                except httpx.TransportError:
                    results["big"] = -1  # closed by the server after its 413

        t = threading.Thread(target=flood)
        t.start()
        estop = c.post("/api/robot/estop", headers=h, timeout=10)
        t.join(timeout=30)
        assert not t.is_alive(), "the 10 MB request was not answered within 30 s"
        assert estop.status_code == 200, estop.text
        assert results["big"] in (413, -1)
        assert c.get("/api/health", timeout=10).status_code == 200
