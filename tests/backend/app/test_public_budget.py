"""The public stiffness calculator stays public, bounded per client (issue 15, finding 1);
the dashboard's two maps at once are computed one after the other, not refused."""

from __future__ import annotations

from pathlib import Path

from fastapi.testclient import TestClient

from backend.app.main import create_app
from backend.app.security import ClientBudget
from tests.backend.app.conftest import make_settings

BODY = {"q_rad": [0.5236, 0.5236], "kx_n_per_m": 1500, "ky_n_per_m": 1500, "method": "paper"}
MAPS = {"kx_n_per_m": 1000, "ky_n_per_m": 1000, "method": "paper", "step_rad": 0.2}


def test_requests_per_client_and_minute(tmp_path: Path) -> None:
    app = create_app(make_settings(tmp_path, public_map_requests_per_minute=3))
    with TestClient(app, client=("198.51.100.1", 1)) as a:
        codes = [a.post("/api/stiffness/map", json=BODY).status_code for _ in range(3)]
        assert codes == [200, 200, 200]
        r = a.post("/api/stiffness/maps", json=MAPS)
        assert r.status_code == 429
        assert int(r.headers["Retry-After"]) >= 1
        assert "from this address" in r.json()["detail"]
        with TestClient(app, client=("198.51.100.2", 1)) as b:
            assert b.post("/api/stiffness/maps", json=MAPS).status_code == 200


def test_requests_in_progress_per_client() -> None:
    b = ClientBudget(per_minute=100, per_client=2)
    assert b.enter("a")
    assert b.enter("a")
    assert not b.enter("a")  # a third at once
    assert b.enter("b")
    b.leave("a")
    assert b.enter("a")


def test_a_slot_is_released_after_a_refused_map(tmp_path: Path) -> None:
    with TestClient(create_app(make_settings(tmp_path))) as c:
        for _ in range(3):  # a 422 must not keep the (single) slot
            r = c.post("/api/stiffness/maps", json={**MAPS, "step_rad": 1e-6})
            assert r.status_code == 422, r.text
        assert c.post("/api/stiffness/maps", json=MAPS).status_code == 200


def test_two_maps_at_once_both_answered_a_third_refused(tmp_path: Path) -> None:
    import asyncio

    import httpx

    app = create_app(make_settings(tmp_path, public_maps_in_flight=1))

    async def run() -> list[int]:
        transport = httpx.ASGITransport(app=app, client=("198.51.100.3", 1))
        async with httpx.AsyncClient(transport=transport, base_url="http://t") as c:
            big = {**MAPS, "step_rad": 0.02}  # ~0.5 s each: the three overlap
            rs = await asyncio.gather(*(c.post("/api/stiffness/maps", json=big) for _ in range(3)))
        return sorted(r.status_code for r in rs)

    with TestClient(app):  # the lifespan (the app's context) runs
        assert asyncio.run(run()) == [200, 200, 429]
