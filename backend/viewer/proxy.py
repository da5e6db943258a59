"""The authenticated reverse proxy in front of the loopback viser server (layer: backend viewer,
ASGI edge).

:class:`ViewerProxy` is a Starlette sub-application the service mounts under one path (say
``/viewer``). Behind the same login as the dashboard (an injected ``authenticate`` callable):

- ``GET /`` redirects to ``view``; ``GET /view`` is viser's page (its single-file client),
  fetched from the loopback port with httpx. Unauthenticated HTTP is a 401. The page is served
  at ``/view`` rather than ``/`` because viser's client derives its websocket URL from the page
  URL minus a trailing slash: ``/viewer/view`` -> ``ws://…/viewer/view``, which stays inside
  the mount.
- ``WS /view`` is proxied to viser's websocket. An unauthenticated handshake or an Origin that
  is not on the allow-list is accepted and closed at once with code 1008 (so a browser sees
  the code). Each proxied connection gets a one-time token in a header on the upstream
  connection (:mod:`backend.viewer.registry`), so viser's callbacks know who clicked. The
  login is re-checked every ``revalidate_s``; a logged-out session is closed with 1008.
- Messages from the browser are filtered before they reach viser: only the message types the
  view uses pass (camera, GUI value updates, transform-control drags); a GUI update may only
  set ``value`` (viser would otherwise let a client overwrite any property of a control, e.g.
  ``disabled`` or ``max``); share-link requests, uploads and everything else are dropped.
- ``page_scripts`` (name -> JavaScript) are the service's own additions to viser's page: each
  is served at ``GET /<name>`` (same login) and loaded by a ``<script src>`` inserted before the
  page's ``</head>``, with its ``data-*`` attributes (e.g. the Esc key's e-stop,
  :mod:`backend.app.viewer`). viser's client is a single file that takes no plug-ins; this is
  the one place its page is changed.
"""

from __future__ import annotations

import asyncio
import contextlib
import html
import inspect
import logging
from collections.abc import Awaitable, Callable, Collection, Mapping
from dataclasses import dataclass, field
from typing import Any

import httpx
import msgspec
import websockets.asyncio.client
import websockets.exceptions
from starlette.applications import Starlette
from starlette.requests import HTTPConnection, Request
from starlette.responses import PlainTextResponse, RedirectResponse, Response
from starlette.routing import Route, WebSocketRoute
from starlette.websockets import WebSocket, WebSocketDisconnect
from websockets.typing import Subprotocol

from backend.viewer.registry import TOKEN_HEADER, ConnectionRegistry

__all__ = [
    "ALLOWED_CLIENT_MESSAGES",
    "Authenticate",
    "PageScript",
    "ViewerProxy",
    "allowed_client_message",
]

_log = logging.getLogger(__name__)

Authenticate = Callable[[HTTPConnection], object | Awaitable[object | None] | None]
"""Who is behind a request or websocket handshake (e.g. from the session cookie), or None."""

#: Message types a browser may send to viser through the proxy.
ALLOWED_CLIENT_MESSAGES = frozenset(
    {
        "ViewerCameraMessage",
        "GuiUpdateMessage",
        "TransformControlsUpdateMessage",
        "TransformControlsDragStartMessage",
        "TransformControlsDragEndMessage",
    }
)
#: Largest browser -> viser message passed on (camera and GUI messages are ~200 bytes).
MAX_CLIENT_MESSAGE_BYTES = 16 * 1024
_UPSTREAM_MAX_BYTES = 50 * 1024 * 1024  # viser's own limit (large scene messages)
_SECURITY_HEADERS = {
    "Cache-Control": "no-store",
    "X-Content-Type-Options": "nosniff",
    "X-Frame-Options": "DENY",
    "Content-Security-Policy": "frame-ancestors 'none'",
    "Referrer-Policy": "no-referrer",
}
_PASSED_RESPONSE_HEADERS = ("content-type",)
_decoder = msgspec.msgpack.Decoder()


@dataclass(frozen=True)
class PageScript:
    """A script the proxy adds to viser's page.

    Attributes:
        source: the JavaScript, UTF-8 (served as ``text/javascript``).
        data: ``data-*`` attributes of its ``<script>`` tag (names without ``data-``); the
            script reads them from ``document.currentScript.dataset``.
    """

    source: bytes
    data: Mapping[str, str] = field(default_factory=dict)


def allowed_client_message(raw: bytes) -> bool:
    """Whether a binary browser -> viser message may pass (see the module docstring)."""
    if len(raw) > MAX_CLIENT_MESSAGE_BYTES:
        return False
    try:
        message = _decoder.decode(raw)
    except msgspec.DecodeError:
        return False
    if not isinstance(message, dict):
        return False
    kind = message.get("type")
    if kind not in ALLOWED_CLIENT_MESSAGES:
        return False
    if kind == "GuiUpdateMessage":
        updates = message.get("updates")
        return isinstance(updates, dict) and set(updates) == {"value"}
    return True


class ViewerProxy:
    """Starlette sub-application proxying viser's page and websocket behind the login.

    Args:
        upstream_port: returns viser's loopback port (None while the viewer is stopped).
        authenticate: the service's login check for a request or handshake.
        allowed_origins: exact Origin values accepted on the websocket
            (e.g. ``{"https://clinic.example"}``).
        registry: shared with the :class:`~backend.viewer.server.ViewerService`.
        max_connections: concurrent websocket connections (more are closed with 1013).
        revalidate_s: how often an open websocket's login is re-checked.
        same_origin_frames: let pages of the same origin embed the view in an iframe (the
            service's dashboard does); by default no page may frame it.
        page_scripts: scripts added to viser's page, by file name (a plain name such as
            ``esc-estop.js``); see the module docstring.
    """

    def __init__(
        self,
        *,
        upstream_port: Callable[[], int | None],
        authenticate: Authenticate,
        allowed_origins: Collection[str],
        registry: ConnectionRegistry,
        max_connections: int = 32,
        revalidate_s: float = 5.0,
        same_origin_frames: bool = False,
        page_scripts: Mapping[str, PageScript] | None = None,
    ) -> None:
        if not allowed_origins:
            raise ValueError("allowed_origins must name at least one origin")
        if max_connections < 1 or not revalidate_s > 0.0:
            raise ValueError("max_connections must be >= 1 and revalidate_s positive")
        self._upstream_port = upstream_port
        self._authenticate = authenticate
        self.allowed_origins = frozenset(o.rstrip("/") for o in allowed_origins)
        self.registry = registry
        self.max_connections = max_connections
        self.revalidate_s = revalidate_s
        self.connections = 0
        self.dropped_messages = 0
        self._http: httpx.AsyncClient | None = None
        self._headers = dict(_SECURITY_HEADERS)
        if same_origin_frames:
            self._headers["X-Frame-Options"] = "SAMEORIGIN"
            self._headers["Content-Security-Policy"] = "frame-ancestors 'self'"
        self.page_scripts = dict(page_scripts or {})
        for name in self.page_scripts:
            if not name.endswith(".js") or not name.replace("-", "").replace(".", "").isalnum():
                raise ValueError(f"page script name {name!r}: letters, digits, '-' and '.js'")
        script_routes = [
            Route(f"/{name}", self._script, methods=["GET", "HEAD"]) for name in self.page_scripts
        ]
        self.app = Starlette(
            routes=[
                Route("/", self._index, methods=["GET", "HEAD"]),
                Route("/view", self._page, methods=["GET", "HEAD"]),
                *script_routes,
                WebSocketRoute("/view", self._websocket),
                Route("/{path:path}", self._asset, methods=["GET", "HEAD"]),
            ],
        )

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        """ASGI entry: mount this object (or :attr:`app`)."""
        await self.app(scope, receive, send)

    async def aclose(self) -> None:
        """Close the upstream HTTP client (call from the lifespan on shut-down)."""
        if self._http is not None:
            await self._http.aclose()
            self._http = None

    # -- auth --------------------------------------------------------------------------------
    async def _principal(self, conn: HTTPConnection) -> object | None:
        try:
            result = self._authenticate(conn)
            if inspect.isawaitable(result):
                result = await result
        except Exception:  # noqa: BLE001 - injected callback: any failure means unauthenticated
            _log.exception("viewer proxy: authenticate failed; treating as unauthenticated")
            return None
        return result

    def _origin_ok(self, conn: HTTPConnection) -> bool:
        origin = conn.headers.get("origin")
        return origin is not None and origin.rstrip("/") in self.allowed_origins

    # -- HTTP --------------------------------------------------------------------------------
    async def _index(self, request: Request) -> Response:
        if await self._principal(request) is None:
            return PlainTextResponse("not authenticated", 401, headers=self._headers)
        return RedirectResponse("view", 307, headers=self._headers)

    async def _page(self, request: Request) -> Response:
        response = await self._forward(request, "/")
        if response.status_code != 200 or not self.page_scripts or request.method != "GET":
            return response
        body = bytes(response.body)
        at = body.rfind(b"</head>")
        if at < 0:
            _log.warning("viewer proxy: viser's page has no </head>; scripts not added")
            return response
        tags = b"".join(self._script_tag(name).encode() for name in self.page_scripts)
        headers = {k: v for k, v in response.headers.items() if k != "content-length"}
        return Response(body[:at] + tags + body[at:], 200, headers=headers)

    def _script_tag(self, name: str) -> str:
        data = "".join(
            f' data-{html.escape(k)}="{html.escape(v)}"'
            for k, v in self.page_scripts[name].data.items()
        )
        return f'<script src="{html.escape(name)}"{data}></script>'

    async def _script(self, request: Request) -> Response:
        if await self._principal(request) is None:
            return PlainTextResponse("not authenticated", 401, headers=self._headers)
        name = request.url.path.rsplit("/", 1)[-1]
        headers = {**self._headers, "content-type": "text/javascript; charset=utf-8"}
        return Response(self.page_scripts[name].source, 200, headers=headers)

    async def _asset(self, request: Request) -> Response:
        return await self._forward(request, "/" + request.path_params["path"])

    async def _forward(self, request: Request, path: str) -> Response:
        if await self._principal(request) is None:
            return PlainTextResponse("not authenticated", 401, headers=self._headers)
        port = self._upstream_port()
        if port is None:
            return PlainTextResponse("the viewer is not running", 503, headers=self._headers)
        if self._http is None:
            self._http = httpx.AsyncClient(timeout=10.0, trust_env=False)
        # Only what viser needs goes upstream: never the cookie or any credential. Identity
        # encoding: httpx would decode a gzip body, and the page is fetched once per visit.
        headers = {"Accept-Encoding": "identity"}
        try:
            upstream = await self._http.request(
                request.method, f"http://127.0.0.1:{port}{path}", headers=headers
            )
        except httpx.HTTPError as exc:
            _log.warning("viewer proxy: upstream HTTP failed: %s", exc)
            return PlainTextResponse("the viewer is not reachable", 502, headers=self._headers)
        out_headers = dict(self._headers)
        for name in _PASSED_RESPONSE_HEADERS:
            if name in upstream.headers:
                out_headers[name] = upstream.headers[name]
        return Response(upstream.content, upstream.status_code, headers=out_headers)

    # -- websocket ---------------------------------------------------------------------------
    async def _refuse(
        self, websocket: WebSocket, subprotocol: str | None, reason: str, code: int = 1008
    ) -> None:
        _log.warning("viewer proxy: websocket refused (%s)", reason)
        await websocket.accept(subprotocol=subprotocol)
        await websocket.close(code, reason)

    async def _websocket(self, websocket: WebSocket) -> None:
        offered = [p for p in websocket.scope.get("subprotocols", []) if p.startswith("viser-v")]
        subprotocol = offered[0] if offered else None
        if not self._origin_ok(websocket):
            await self._refuse(websocket, subprotocol, "origin not allowed")
            return
        principal = await self._principal(websocket)
        if principal is None:
            await self._refuse(websocket, subprotocol, "not authenticated")
            return
        port = self._upstream_port()
        if port is None:
            await self._refuse(websocket, subprotocol, "viewer not running", 1013)
            return
        if self.connections >= self.max_connections:
            await self._refuse(websocket, subprotocol, "too many viewers", 1013)
            return
        self.connections += 1
        token = self.registry.open(principal)
        try:
            await self._relay(websocket, subprotocol, port, token)
        finally:
            self.registry.close(token)
            self.connections -= 1

    async def _relay(  # noqa: C901 - one relay with its error handling in one place
        self, websocket: WebSocket, subprotocol: str | None, port: int, token: str
    ) -> None:
        try:
            upstream = await websockets.asyncio.client.connect(
                f"ws://127.0.0.1:{port}/",
                subprotocols=[Subprotocol(subprotocol)] if subprotocol else None,
                additional_headers={TOKEN_HEADER: token},
                compression=None,
                max_size=_UPSTREAM_MAX_BYTES,
                open_timeout=5.0,
                proxy=None,
            )
        except (OSError, websockets.exceptions.WebSocketException, TimeoutError) as exc:
            _log.warning("viewer proxy: upstream websocket failed: %s", exc)
            await self._refuse(websocket, subprotocol, "viewer not reachable", 1011)
            return
        await websocket.accept(subprotocol=upstream.subprotocol)
        close_code, close_reason = 1000, ""

        async def downstream_to_upstream() -> None:
            while True:
                message = await websocket.receive()
                if message["type"] == "websocket.disconnect":
                    return
                data = message.get("bytes")
                if data is not None and allowed_client_message(data):
                    await upstream.send(data)
                else:
                    self.dropped_messages += 1

        async def upstream_to_downstream() -> None:
            async for data in upstream:
                if isinstance(data, bytes):
                    await websocket.send_bytes(data)

        async def revalidate() -> None:
            nonlocal close_code, close_reason
            while True:
                await asyncio.sleep(self.revalidate_s)
                if await self._principal(websocket) is None:
                    close_code, close_reason = 1008, "session ended"
                    return

        tasks = [
            asyncio.create_task(downstream_to_upstream()),
            asyncio.create_task(upstream_to_downstream()),
            asyncio.create_task(revalidate()),
        ]
        try:
            done, _pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for task in done:
                error = task.exception()
                if error is not None and not isinstance(
                    error, WebSocketDisconnect | websockets.exceptions.ConnectionClosed
                ):
                    _log.warning("viewer proxy: relay ended: %r", error)
            if tasks[1] in done and close_code == 1000:
                rc = upstream.close_code
                # viser closing an upstream connection (e.g. an unknown token: 1008) is passed on.
                close_code, close_reason = (rc, upstream.close_reason or "") if rc else (1011, "")
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
            await upstream.close()
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await websocket.close(close_code if close_code != 1005 else 1000, close_reason)
