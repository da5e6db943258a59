"""ASGI middleware of the service: bounded request bodies (layer: backend app edge).

Pure ASGI (no ``BaseHTTPMiddleware``: it would buffer and add a task per request). Installed
by :func:`install_middleware`; the order, outermost first, is written there once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from starlette.datastructures import Headers
from starlette.exceptions import HTTPException
from starlette.responses import JSONResponse
from starlette.types import ASGIApp, Message, Receive, Scope, Send

if TYPE_CHECKING:
    from fastapi import FastAPI

    from backend.app.settings import Settings

__all__ = ["BodyLimit", "BodyTooLargeError", "install_middleware"]


def install_middleware(app: FastAPI, settings: Settings) -> None:
    """Add the service's middleware to ``app``. Outermost first: the body limit."""
    # add_middleware puts each one outside the ones added before: add innermost first.
    app.add_middleware(BodyLimit, max_bytes=settings.max_body_bytes)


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
