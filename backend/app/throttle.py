"""What an anonymous client may make the public stiffness calculator do (layer: backend app).

``POST /api/stiffness/map`` and ``/maps`` stay public (pure computation on no patient data;
the README's first example). Their cost is bounded per request (the body limit, the fixed-size
mapping, ``max_map_points``) and per client here: ``public_map_requests_per_minute`` requests
per client (429 with Retry-After), and for the workspace maps (up to ~0.6 s of CPU each) two in
progress per client (the dashboard's Maps page asks for two at once; a third is 429), computed
``public_maps_in_flight`` at a time in all (the others wait their turn, at most
:data:`MAP_QUEUE_WAIT_S`, then 503): the CPU they take from the live stream and the e-stop path
is bounded whoever sends them.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

from fastapi import FastAPI, HTTPException, Request, status

from backend.app.security import ClientBudget, TooManyAttemptsError
from backend.app.settings import Settings

__all__ = ["MAP_QUEUE_WAIT_S", "install_public_budget", "public_call", "public_map_slot"]

MAP_QUEUE_WAIT_S = 20.0
MAPS_PER_CLIENT = 2


def install_public_budget(app: FastAPI, settings: Settings) -> None:
    """Give ``app`` its per-client budget of the public calculator."""
    app.state.public_budget = ClientBudget(
        per_minute=settings.public_map_requests_per_minute, per_client=MAPS_PER_CLIENT
    )
    app.state.public_map_slots = asyncio.Semaphore(settings.public_maps_in_flight)


def _client(request: Request) -> str:
    return request.client.host if request.client else "?"


def _count(request: Request) -> ClientBudget:
    budget: ClientBudget = request.app.state.public_budget
    try:
        budget.hit(_client(request))
    except TooManyAttemptsError as exc:
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            detail=f"too many stiffness calculations from this address: {exc}",
            headers={"Retry-After": str(int(exc.retry_after_s) + 1)},
        ) from exc
    return budget


async def public_call(request: Request) -> None:
    """A dependency: one request of the client's per-minute budget."""
    _count(request)


async def public_map_slot(request: Request) -> AsyncIterator[None]:
    """A dependency: one request of the budget and one of the workspace-map slots, held while
    the route computes."""
    budget = _count(request)
    client = _client(request)
    if not budget.enter(client):
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            detail="workspace maps for this address are still being computed: wait for them",
            headers={"Retry-After": "1"},
        )
    try:
        slots: asyncio.Semaphore = request.app.state.public_map_slots
        try:
            await asyncio.wait_for(slots.acquire(), MAP_QUEUE_WAIT_S)
        except TimeoutError as exc:
            raise HTTPException(
                status.HTTP_503_SERVICE_UNAVAILABLE,
                detail="the server is busy computing other workspace maps: try again shortly",
                headers={"Retry-After": "5"},
            ) from exc
        try:
            yield
        finally:
            slots.release()
    finally:
        budget.leave(client)
