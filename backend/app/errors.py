"""Error responses (layer: backend app).

- 422 (validation): FastAPI's default handler echoes the whole offending input (a 10 MB body
  came back as an 8 MB answer) and encodes it recursively (nested JSON ~500 deep was a 500
  from a ``RecursionError``). Here each error's ``input`` is a short preview: numbers and short
  strings as they are (NaN and infinity as strings: JSON has neither), anything else as a
  bounded text of at most :data:`MAX_INPUT_PREVIEW_CHARS` characters made without recursion.
- 400 (an unparseable body) becomes the 422 every route documents.
- 405 names every method the address accepts, in its ``Allow`` header and its message.
- A body over the limit is refused before parsing by :class:`backend.app.middleware.BodyLimit`.
"""

from __future__ import annotations

import math
import reprlib
from typing import Any

from fastapi import FastAPI, Request, status
from fastapi.encoders import jsonable_encoder
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.routing import Match

__all__ = ["MAX_INPUT_PREVIEW_CHARS", "input_preview", "install_error_handlers"]

MAX_INPUT_PREVIEW_CHARS = 120
MAX_ERRORS = 20
"""Validation errors reported per request (a list of a million bad numbers is one message)."""

# reprlib bounds depth (maxlevel), items per container and string lengths, so its text is
# short and its recursion shallow whatever the input.
_repr = reprlib.Repr()
_repr.maxlevel = 3
_repr.maxtuple = _repr.maxlist = _repr.maxdict = _repr.maxset = 4
_repr.maxstring = _repr.maxother = 40


def input_preview(value: Any) -> Any:
    """What a 422 shows of an offending input: JSON scalars as they are (a non-finite number
    as its text), a long string cut, containers as a bounded text."""
    if value is None or isinstance(value, bool | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else str(value)
    if isinstance(value, str):
        if len(value) <= MAX_INPUT_PREVIEW_CHARS:
            return value
        return value[: MAX_INPUT_PREVIEW_CHARS - 1] + "…"
    text = _repr.repr(value)
    if len(text) > MAX_INPUT_PREVIEW_CHARS:
        text = text[: MAX_INPUT_PREVIEW_CHARS - 1] + "…"
    return text


def _bounded(error: Any) -> dict[str, Any]:
    """One pydantic error with its input replaced by a preview and its context as text."""
    out: dict[str, Any] = {
        "type": str(error.get("type", "")),
        "loc": [
            p if isinstance(p, int) else str(p)[:MAX_INPUT_PREVIEW_CHARS]
            for p in error.get("loc", ())
        ][:10],
        "msg": str(error.get("msg", ""))[:500],
        "input": input_preview(error.get("input")),
    }
    ctx = error.get("ctx")
    if isinstance(ctx, dict):
        out["ctx"] = {
            str(k)[:40]: input_preview(v if _scalar(v) else str(v)) for k, v in ctx.items()
        }
    return out


def _scalar(v: Any) -> bool:
    return v is None or isinstance(v, bool | int | float | str)


async def _validation_error(_request: Request, exc: Exception) -> JSONResponse:
    if not isinstance(exc, RequestValidationError):
        raise TypeError(f"registered for RequestValidationError, got {type(exc).__name__}")
    errors = exc.errors()
    detail = [_bounded(e) for e in errors[:MAX_ERRORS]]
    if len(errors) > MAX_ERRORS:
        detail.append(
            {
                "type": "too_many_errors",
                "loc": [],
                "msg": f"{len(errors) - MAX_ERRORS} more errors not shown",
                "input": None,
            }
        )
    return JSONResponse(
        status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
        content={"detail": jsonable_encoder(detail)},
    )


async def _http_error(request: Request, exc: Exception) -> Response:
    if not isinstance(exc, StarletteHTTPException):
        raise TypeError(f"registered for HTTPException, got {type(exc).__name__}")
    if exc.status_code == status.HTTP_400_BAD_REQUEST:
        # FastAPI answers an unparseable body with a bare 400; every route documents 422 for
        # invalid input, so say that.
        return JSONResponse(
            status_code=status.HTTP_422_UNPROCESSABLE_CONTENT,
            content={"detail": f"malformed request body: {exc.detail}"},
        )
    if exc.status_code == status.HTTP_405_METHOD_NOT_ALLOWED:
        # Starlette names the methods of the first route whose path matched; a path served
        # by several routes (GET and POST /api/patients) allows all of theirs.
        allow = ", ".join(sorted(_allowed_methods(request)))
        return JSONResponse(
            status_code=exc.status_code,
            content={"detail": f"this address does not accept {request.method}: use {allow}"},
            headers={"Allow": allow},
        )
    return await http_exception_handler(request, exc)


_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


def _allowed_methods(request: Request) -> set[str]:
    # Ask every route whether it would take the request with another method (FastAPI nests
    # included routers: their routes are reached through ``matches`` only).
    allowed = set()
    for method in _METHODS:
        scope = {**request.scope, "method": method}
        if any(route.matches(scope)[0] is Match.FULL for route in request.app.router.routes):
            allowed.add(method)
    return allowed or {"GET"}


def install_error_handlers(app: FastAPI) -> None:
    """Register the project's error handlers on ``app``."""
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
