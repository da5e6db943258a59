"""ASGI middleware of the service: bounded request bodies, the Origin check of cookie-
authenticated changes (CSRF) and the security headers of every response (layer: backend app
edge).

Pure ASGI (no ``BaseHTTPMiddleware``: it would buffer and add a task per request). Installed
by :func:`install_middleware`; the order, outermost first, is written there once.
"""

from __future__ import annotations

import base64
import hashlib
import re
from collections.abc import Collection
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from starlette.datastructures import Headers, MutableHeaders
from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

if TYPE_CHECKING:
    from fastapi import FastAPI

    from backend.app.settings import Settings

__all__ = [
    "BodyLimit",
    "BodyTooLargeError",
    "OriginCheck",
    "SecurityHeaders",
    "install_middleware",
]

_COOKIE = "rehab_session"  # backend.app.deps.COOKIE_NAME (deps imports the app; not here)


def install_middleware(app: FastAPI, settings: Settings) -> None:
    """Add the service's middleware to ``app``. Outermost first: the security headers (so a
    refusal by the next ones carries them too), the Origin check, the body limit."""
    # add_middleware puts each one outside the ones added before: add innermost first.
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(OriginCheck, allowed_origins=settings.own_origins())
    gate_port = (
        settings.resolved_gate_port()
        if settings.gate_enabled and settings.gate_url is None
        else None
    )
    app.add_middleware(SecurityHeaders, hsts=settings.cookie_secure, gate_port=gate_port)
    from backend.app.throttle import install_public_budget

    install_public_budget(app, settings)


async def _refuse(scope: Scope, receive: Receive, send: Send, status: int, detail: str) -> None:
    await JSONResponse({"detail": detail}, status_code=status)(scope, receive, send)


_UNSAFE = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_NO_COOKIE_NEEDED = frozenset({"/api/auth/token"})
"""Routes that do not use the session cookie (a stale one in a script's cookie jar is no
reason to refuse them); a foreign Origin is refused there too (log-in CSRF)."""


def _origin_of(url: str) -> str | None:
    parts = urlsplit(url)
    if not parts.scheme or not parts.netloc:
        return None
    return f"{parts.scheme}://{parts.netloc}"


class OriginCheck:
    """Cross-site request forgery: an unsafe request (POST, PUT, PATCH, DELETE) that the
    browser's session cookie would authenticate must come from an allowed Origin.

    - ``Authorization: Bearer`` requests (scripts, API tokens) pass: a browser never adds that
      header across sites.
    - Otherwise the ``Origin`` header (or, without it, the ``Referer``'s origin) must be one
      of ``allowed_origins`` (:meth:`backend.app.settings.Settings.own_origins`) if it is
      given, and must be given when the request carries the session cookie.

    SameSite=strict alone is not enough: a page on another port of the same host, or on a
    sibling subdomain, is "same-site" and its forms carry the cookie.
    """

    def __init__(self, app: ASGIApp, *, allowed_origins: Collection[str]) -> None:
        self.app = app
        self.allowed = frozenset(o.rstrip("/") for o in allowed_origins)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in _UNSAFE:
            await self.app(scope, receive, send)
            return
        headers = Headers(scope=scope)
        if headers.get("authorization", "").lower().startswith("bearer "):
            await self.app(scope, receive, send)
            return
        origin = headers.get("origin")
        if origin is None and (referer := headers.get("referer")) is not None:
            origin = _origin_of(referer) or "null"
        if origin is not None and origin.rstrip("/") not in self.allowed:
            await _refuse(
                scope,
                receive,
                send,
                403,
                f"refused: this change was sent from another site ({origin[:100]}). Use the "
                "dashboard at its own address, or add that address to REHAB_ALLOWED_ORIGINS",
            )
            return
        if origin is None and scope["path"] not in _NO_COOKIE_NEEDED and _has_cookie(headers):
            await _refuse(
                scope,
                receive,
                send,
                403,
                "refused: a change signed in by the browser's session cookie needs an Origin "
                "header (browsers send one); scripts send Authorization: Bearer instead",
            )
            return
        await self.app(scope, receive, send)


def _has_cookie(headers: Headers) -> bool:
    return any(
        part.strip().startswith(_COOKIE + "=")
        for value in headers.getlist("cookie")
        for part in value.split(";")
    )


_CSP = (
    "default-src 'self'; script-src 'self'{hashes}; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data: blob:; font-src 'self' data:; connect-src 'self'{connect}; "
    "frame-src 'self'; worker-src 'self' blob:; object-src 'none'; base-uri 'self'; "
    "form-action 'self'; frame-ancestors 'self'"
)
_INLINE_SCRIPT = re.compile(rb"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", re.S | re.I)
_HASHED_HTML_MAX_BYTES = 256 * 1024


def content_security_policy(
    inline_scripts: Collection[bytes] = (), connect: Collection[str] = ()
) -> str:
    """The service's CSP; ``inline_scripts`` (their exact text) are allowed by their hashes,
    and nothing else inline is; ``connect``: origins beyond this one that pages may fetch from
    (the e-stop gate on its own port)."""
    hashes = "".join(
        f" 'sha256-{base64.b64encode(hashlib.sha256(s).digest()).decode()}'" for s in inline_scripts
    )
    return _CSP.format(hashes=hashes, connect="".join(f" {c}" for c in connect))


_HOSTNAME = re.compile(r"^(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9.-]+)(:\d+)?$")


def _gate_origin(scope: Scope, gate_port: int | None) -> tuple[str, ...]:
    """The e-stop gate's origin as the page reaches it: the request's own host name (from the
    Host header, checked to be a plain host name) on the gate's port."""
    if gate_port is None:
        return ()
    host = Headers(scope=scope).get("host", "")
    m = _HOSTNAME.match(host)
    if m is None:
        return ()
    scheme = "https" if scope.get("scheme") == "https" else "http"
    return (f"{scheme}://{m.group(1)}:{gate_port}",)


class SecurityHeaders:
    """Security headers on every HTTP response that does not set its own (the 3D view's proxy
    sets its own): a Content-Security-Policy under which an injected ``<script>`` does not run
    (scripts only from this origin; no ``'unsafe-inline'``), framing only by this origin (the
    dashboard embeds the 3D view), ``nosniff``, ``Referrer-Policy: same-origin`` and, behind
    HTTPS (``cookie_secure``), HSTS.

    The offline API docs (``/docs``, ``/redoc``) are HTML with one inline script that starts
    Swagger UI / ReDoc: for a small HTML answer the inline scripts' SHA-256 hashes are added
    to its CSP, so exactly those run (computed from the answer itself: a new fastapi-offline
    version cannot silently break it, and an injected script has another hash).
    """

    def __init__(self, app: ASGIApp, *, hsts: bool, gate_port: int | None = None) -> None:
        self.app = app
        self.hsts = hsts
        self.gate_port = gate_port

    def _add(
        self, headers: MutableHeaders, inline: Collection[bytes], connect: Collection[str] = ()
    ) -> None:
        defaults = {
            "content-security-policy": content_security_policy(inline, connect),
            "x-frame-options": "SAMEORIGIN",
            "x-content-type-options": "nosniff",
            "referrer-policy": "same-origin",
            "cross-origin-opener-policy": "same-origin",
        }
        if self.hsts:
            defaults["strict-transport-security"] = "max-age=31536000"
        for k, v in defaults.items():
            if k not in headers:
                headers[k] = v

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        held: Message | None = None
        body = bytearray()
        connect = _gate_origin(scope, self.gate_port)

        async def send_with_headers(message: Message) -> None:
            nonlocal held
            if message["type"] == "http.response.start":
                headers = MutableHeaders(scope=message)
                html = headers.get("content-type", "").startswith("text/html")
                length = int(headers.get("content-length", "0") or 0)
                if html and 0 < length <= _HASHED_HTML_MAX_BYTES:
                    held = message  # the body's inline scripts decide the CSP
                    return
                self._add(headers, (), connect)
                await send(message)
                return
            if held is not None and message["type"] == "http.response.body":
                body.extend(message.get("body", b""))
                if message.get("more_body", False):
                    return
                self._add(MutableHeaders(scope=held), _INLINE_SCRIPT.findall(bytes(body)), connect)
                await send(held)
                held = None
                await send({"type": "http.response.body", "body": bytes(body)})
                return
            await send(message)

        await self.app(scope, receive, send_with_headers)


def _too_large_text(limit_bytes: int) -> str:
    return (
        f"the request body is too large: at most {limit_bytes} bytes "
        f"({limit_bytes / 1024:.0f} KiB) are accepted"
    )


class BodyTooLargeError(HTTPException):
    """A body without (or with a false) Content-Length grew past the limit while read; FastAPI
    lets an ``HTTPException`` from the body read through, so the answer is this 413."""

    def __init__(self, limit_bytes: int) -> None:
        super().__init__(413, detail=_too_large_text(limit_bytes), headers={"Connection": "close"})


class BodyLimit:
    """Refuse request bodies over ``max_bytes`` with 413, before anything parses them.

    A ``Content-Length`` over the limit is answered at once, without reading the body; a
    chunked (or understated) body is counted as it arrives and refused as soon as it passes
    the limit. Starlette's own limiter (FastAPI ``max_body_size``) was not used: when the
    length header is over the limit it replaces every answer by a plain-text "Content Too
    Large", which says nothing of the limit.
    """

    def __init__(self, app: ASGIApp, *, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = Headers(scope=scope).get("content-length")
        if length is not None:
            try:
                declared = int(length)
            except ValueError:
                declared = -1
            if declared < 0 or declared > self.max_bytes:
                detail = (
                    _too_large_text(self.max_bytes) if declared > 0 else "invalid Content-Length"
                )
                status = 413 if declared > 0 else 400
                response = JSONResponse(
                    {"detail": detail}, status_code=status, headers={"Connection": "close"}
                )
                await response(scope, receive, send)
                return
        seen = 0

        async def counted() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    raise BodyTooLargeError(self.max_bytes)
            return message

        await self.app(scope, counted, send)
