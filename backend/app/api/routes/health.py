"""``GET /api/health`` (layer: backend app)."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter
from pydantic import BaseModel

router = APIRouter(tags=["health"])


class Health(BaseModel):
    """The service is up."""

    status: Literal["ok"] = "ok"
    version: str


@router.get("/health", response_model=Health, summary="Liveness check")
async def health() -> Health:
    """Answers 200 while the service runs."""
    # async: no I/O, and a thread-pool hop would be most of its cost
    return Health(version="0.1.0")
