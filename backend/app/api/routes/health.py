"""``GET /api/health`` (layer: backend app).

200 while the service can do its work; 503 with the reason while it is degraded: its control
process has ended and a new one is not running yet (restarting, or waiting its back-off). The
deployment's healthcheck (``docker-compose.yml``, the ``Dockerfile``) fails on any non-200.
"""

from __future__ import annotations

import time
from typing import Literal

from fastapi import APIRouter, Request, Response, status
from pydantic import BaseModel, Field

from backend.app.control_watch import LinkState

router = APIRouter(tags=["health"])

VERSION = "0.1.0"


class RobotHealth(BaseModel):
    """The service's link to the control process."""

    state: LinkState = Field(
        description="ok, backoff (waiting before a restart), restarting, stopped, disabled"
    )
    reason: str = Field(description="what is going on, for people")
    failures: int = Field(description="unexpected ends of the control process in a row")
    restarts: int = Field(description="control processes started again since the service started")
    restart_in_s: float | None = Field(description="seconds until the next restart (backoff)")


class Health(BaseModel):
    """The service's health."""

    status: Literal["ok", "degraded"]
    version: str
    reason: str | None = Field(default=None, description="why the service is degraded")
    robot: RobotHealth | None = None


@router.get(
    "/health",
    response_model=Health,
    summary="Health check",
    responses={503: {"model": Health, "description": "Degraded (the reason says why)"}},
)
async def health(request: Request, response: Response) -> Health:
    """200 while the service runs and, when it has a robot, its control process runs; 503
    with the reason while the control process is down (restarting or backing off)."""
    # async: no I/O, and a thread-pool hop would be most of its cost
    ctx = getattr(request.app.state, "ctx", None)
    if ctx is None:
        return Health(status="ok", version=VERSION)
    link = ctx.robot.link()
    now = time.monotonic()
    robot = RobotHealth(
        state=link.state,
        reason=link.reason(now),
        failures=link.failures,
        restarts=link.restarts,
        restart_in_s=link.restart_in_s(now),
    )
    if link.degraded:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
        return Health(status="degraded", version=VERSION, reason=robot.reason, robot=robot)
    return Health(status="ok", version=VERSION, robot=robot)
