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
def health() -> Health:
    """Answers 200 while the service runs."""
    return Health(version="0.1.0")
