"""Shared schema pieces (layer: backend app edge)."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import BaseModel, Field

Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=1e6)]
AnglePair = Annotated[
    list[Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-7.0, le=7.0)]],
    Field(min_length=2, max_length=2),
]


class Message(BaseModel):
    """A plain answer."""

    message: str


class ErrorOut(BaseModel):
    """Every error: ``detail`` says what is wrong (a string, or a list for 422)."""

    detail: Any


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the given error statuses."""
    text = {
        401: "Not authenticated, or the token expired or was revoked.",
        403: "Authenticated, but this role or API-token scope may not do this.",
        404: "No such resource, or not yours (another therapist's data is a 404).",
        409: "Not allowed in the current state; the message says why.",
        422: "Invalid input: the message says what is wrong.",
        429: "Too many login attempts: retry later.",
        503: "The robot is disabled or the control process is not running.",
    }
    return {c: {"model": ErrorOut, "description": text[c]} for c in codes}
