"""Wire-level tests of the viewer through the authenticating proxy (a fake browser speaking
viser's protocol): login, Origin, 1008 refusals, server-side clamping, control and e-stop."""

from __future__ import annotations

import asyncio
import math
from typing import Any

import httpx
import pytest
import viser
import websockets.asyncio.client
from websockets.typing import Subprotocol

from backend.stiffness import Method
from tests.backend.viewer.conftest import Running
from tests.backend.viewer.wire import FakeViewer, Message

pytestmark = pytest.mark.timeout(60)


def _run(coro: Any) -> Any:
    return asyncio.run(coro)


def test_http_needs_login(running: Running) -> None:
    base = f"http://127.0.0.1:{running.port}/viewer"
    with httpx.Client(trust_env=False) as client:
        assert client.get(f"{base}/view").status_code == 401
        assert client.get(f"{base}/").status_code == 401
        assert client.get(f"{base}/anything.js").status_code == 401
        page = client.get(f"{base}/view", headers={"Cookie": running.therapist_cookie})
        assert page.status_code == 200
        assert page.headers["content-type"].startswith("text/html")
        assert page.headers["x-frame-options"] == "DENY"
        assert page.headers["cache-control"] == "no-store"
        assert b"<html" in page.content[:2000].lower()
        index = client.get(
            f"{base}/", headers={"Cookie": running.therapist_cookie}, follow_redirects=False
        )
        assert index.status_code == 307
        assert index.headers["location"] == "view"


@pytest.mark.parametrize(
    ("cookie", "origin", "reason"),
    [
        (None, "same", "not authenticated"),
        ("bogus", "same", "not authenticated"),
        ("therapist", "http://evil.example", "origin not allowed"),
        ("therapist", None, "origin not allowed"),
    ],
)
def test_websocket_refused_with_1008(
    running: Running, cookie: str | None, origin: str | None, reason: str
) -> None:
    cookies = {"therapist": running.therapist_cookie, "bogus": "rehab_viewer_demo=nope"}

    async def go() -> tuple[int | None, str, int]:
        async with FakeViewer(
            running.ws_url,
            cookie=None if cookie is None else cookies[cookie],
            origin=running.origin if origin == "same" else origin,
        ) as fake:
            code, why = await fake.closed()
            return code, why, fake.frames

    code, why, frames = _run(go())
    assert (code, why) == (1008, reason)
    assert frames == 0  # not a single byte of the scene leaked


def test_loopback_connection_without_token_is_closed(running: Running) -> None:
    async def go() -> int | None:
        async with websockets.asyncio.client.connect(
            f"ws://127.0.0.1:{running.service.port}/",
            subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
            proxy=None,
        ) as ws:
            await asyncio.wait_for(ws.wait_closed(), 5.0)
            return ws.close_code

    assert _run(go()) == 1008


async def _connected(running: Running, cookie: str) -> FakeViewer:
    fake = FakeViewer(running.ws_url, cookie=cookie, origin=running.origin)
    await fake.__aenter__()
    await fake.send_camera()
    return fake


def _updates(fake: FakeViewer, uuid: str, start: int) -> list[Message]:
    return [
        m
        for m in fake.messages[start:]
        if m.get("type") == "GuiUpdateMessage" and m.get("uuid") == uuid
    ]


def test_out_of_range_and_non_finite_slider_values_are_clamped(running: Running) -> None:
    async def go() -> None:
        fake = await _connected(running, running.therapist_cookie)
        try:
            k_x = await fake.gui_uuid("k_x (N/m)")
            angle = await fake.gui_uuid("Orientation (°)")
            method = await fake.gui_uuid("Method")
            cases: list[tuple[str, object, object]] = [
                (k_x, 1.0e9, 5000.0),
                (k_x, -7.0, 50.0),
                (k_x, 1200.0, 1200.0),
                (k_x, "nan", 1200.0),  # viser casts with float(): NaN must not pass
                (k_x, "inf", 1200.0),
                (angle, 720.0, 90.0),
                (method, "turbo", "secant"),
            ]
            panel = next(iter(running.service._panels.values()))
            handles: dict[str, Any] = {k_x: panel.k1, angle: panel.angle, method: panel.method}
            for uuid, sent, expected in cases:
                start = len(fake.messages)
                await fake.set_value(uuid, sent)

                def told(
                    uuid: str = uuid,
                    start: int = start,
                    sent: object = sent,
                    expected: object = expected,
                ) -> bool:
                    if sent == expected:
                        return True
                    ups = _updates(fake, uuid, start)
                    return bool(ups) and ups[-1]["updates"]["value"] == expected

                # A deadline for a loaded machine, not a speed.
                deadline = asyncio.get_running_loop().time() + 30.0
                while asyncio.get_running_loop().time() < deadline:
                    if handles[uuid].value == expected and told():
                        break
                    await asyncio.sleep(0.02)
                await asyncio.sleep(0.2)
                # The server's value is the clamped one...
                assert handles[uuid].value == expected, (sent, handles[uuid].value)
                # ...and the browser that sent a bad value is told the clamped one.
                if sent != expected:
                    ups = _updates(fake, uuid, start)
                    assert ups, (sent, "no update of the value reached the browser")
                    assert ups[-1]["updates"]["value"] == expected, (sent, ups[-1])
            # Apply: what reaches the service is the clamped, validated value.
            await fake.set_value(await fake.gui_uuid("Apply"), True)
            for _ in range(600):  # 30 s: a deadline for a loaded machine
                if running.demo.applied:
                    break
                await asyncio.sleep(0.05)
            principal, request = running.demo.applied[-1]
            assert principal == "therapist"
            assert request.k1_n_per_m == 1200.0
            assert request.angle_rad == pytest.approx(math.radians(90.0))
            assert request.method is Method.SECANT
            assert all(math.isfinite(v) for v in (request.k1_n_per_m, request.k2_n_per_m))
        finally:
            await fake.__aexit__(None, None, None)

    _run(go())


def test_viewer_without_control_cannot_apply_or_move_the_hand_but_can_estop(
    running: Running,
) -> None:
    async def go() -> None:
        fake = await _connected(running, running.viewer_cookie)
        try:
            # the GUI panel is narrow and docked to the right edge, where it folds away (it
            # floated over a third of the view)
            theme = await fake.wait_for(lambda m: m.get("type") == "ThemeConfigurationMessage")
            assert theme["control_width"] == "small"
            dock = await fake.wait_for(lambda m: m.get("type") == "GuiSetPanelPositionMessage")
            assert "right" in str(dock), dock
            k_x = await fake.gui_uuid("k_x (N/m)")
            # The controls are shown disabled to a viewer without control...
            await fake.wait_for(
                lambda m: (
                    m.get("type") == "GuiUpdateMessage"
                    and m.get("uuid") == k_x
                    and m["updates"].get("disabled") is True
                )
            )
            # ...and the server refuses them anyway.
            start = len(fake.messages)
            await fake.set_value(k_x, 3000.0)
            await fake.wait_for(
                lambda m: (
                    m.get("type") == "GuiUpdateMessage"
                    and m.get("uuid") == k_x
                    and m["updates"].get("value") == 1500.0
                ),
                start=start,
            )
            await fake.set_value(await fake.gui_uuid("Apply"), True)
            # No hand gizmo is offered, and a forged drag is refused.
            await fake.send(
                {
                    "type": "TransformControlsUpdateMessage",
                    "name": "/hand_control",
                    "wxyz": (1.0, 0.0, 0.0, 0.0),
                    "position": (0.3, 0.3, 0.0),
                    "owner": "",
                }
            )
            await asyncio.sleep(0.5)
            assert running.demo.applied == []
            assert running.demo.hands == []
            assert not any(m.get("type") == "TransformControlsMessage" for m in fake.messages)
            # Forged property writes (enable my controls) are dropped by the proxy.
            dropped = running.proxy.dropped_messages
            await fake.send(
                {"type": "GuiUpdateMessage", "uuid": k_x, "updates": {"disabled": False}}
            )
            await fake.send({"type": "ShareUrlRequest"})
            await asyncio.sleep(0.3)
            assert running.proxy.dropped_messages == dropped + 2
            assert not any(m.get("type") == "ShareUrlUpdated" for m in fake.messages)
            # The e-stop is available to every authenticated viewer (SAFETY.md rule 7).
            await fake.set_value(await fake.gui_uuid("E-STOP — stop the arm"), True)
            for _ in range(100):
                if running.demo.estops:
                    break
                await asyncio.sleep(0.05)
            assert running.demo.estops == ["viewer"]
        finally:
            await fake.__aexit__(None, None, None)

    _run(go())


def test_controller_drags_the_simulated_hand_within_the_workspace(running: Running) -> None:
    async def go() -> None:
        fake = await _connected(running, running.therapist_cookie)
        try:
            gizmo = await fake.wait_for(lambda m: m.get("type") == "TransformControlsMessage")
            owner = gizmo.get("owner", "")
            for position in ((0.30, 0.25, 0.0), (5.0, 0.0, 0.0)):
                await fake.send(
                    {
                        "type": "TransformControlsUpdateMessage",
                        "name": gizmo["name"],
                        "wxyz": (1.0, 0.0, 0.0, 0.0),
                        "position": position,
                        "owner": owner,
                    }
                )
                await asyncio.sleep(0.3)
            await fake.send(
                {"type": "TransformControlsDragEndMessage", "name": gizmo["name"], "owner": owner}
            )
            await asyncio.sleep(0.3)
        finally:
            await fake.__aexit__(None, None, None)

    _run(go())
    targets = [p for who, p in running.demo.hands if who == "therapist" and p is not None]
    assert targets, running.demo.hands
    r_max = running.demo.geometry.r_max_m
    assert all(math.hypot(*p) < r_max for p in targets)


def test_share_link_is_refused_server_side(running: Running) -> None:
    server = running.service._server
    assert server is not None
    assert server.request_share_url() is None
    from viser import _messages

    assert _messages.ShareUrlRequest not in server._websock_server._incoming_handlers


def test_page_scripts_are_added_to_the_page_and_served_behind_the_login(running: Running) -> None:
    """The service's additions to viser's page (the Esc key's e-stop): a ``<script src>`` with
    its data attributes before ``</head>``, the script itself behind the same login."""
    from backend.viewer import ESC_ESTOP_SCRIPT_NAME, ViewerProxy, esc_estop_script

    proxy = ViewerProxy(
        upstream_port=lambda: running.service.port,
        authenticate=lambda conn: "someone" if conn.cookies.get("ok") == "1" else None,
        allowed_origins={running.origin},
        registry=running.proxy.registry,
        page_scripts={ESC_ESTOP_SCRIPT_NAME: esc_estop_script("/api/robot/estop")},
    )

    async def go() -> None:
        transport = httpx.ASGITransport(app=proxy.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://proxy") as c:
            assert (await c.get("/esc-estop.js")).status_code == 401
            assert (await c.get("/view")).status_code == 401
            c.cookies.set("ok", "1")
            page = await c.get("/view")
            assert page.status_code == 200
            tag = b'<script src="esc-estop.js" data-estop-url="/api/robot/estop"></script>'
            head_end = page.content.index(b"</head>")
            assert page.content[head_end - len(tag) : head_end] == tag
            assert int(page.headers["content-length"]) == len(page.content)
            script = await c.get("/esc-estop.js")
            assert script.status_code == 200
            assert script.headers["content-type"].startswith("text/javascript")
            assert b'addEventListener("keydown"' in script.content
        await proxy.aclose()

    _run(go())


def test_page_script_names_are_plain_file_names(running: Running) -> None:
    from backend.viewer import PageScript, ViewerProxy

    with pytest.raises(ValueError, match="page script name"):
        ViewerProxy(
            upstream_port=lambda: None,
            authenticate=lambda _conn: None,
            allowed_origins={running.origin},
            registry=running.proxy.registry,
            page_scripts={"../x.js": PageScript(source=b"")},
        )
