"""``WS /api/sessions/{id}/live``: the live state stream (layer: backend app).

Authenticated by the session cookie (browsers) or an ``Authorization: Bearer`` header
(scripts); a browser's ``Origin`` must be in the allow-list. Anything else is closed with code
1008 (policy violation). Tokens never travel in the URL.
"""

from __future__ import annotations

import asyncio
import contextlib
import uuid

from fastapi import APIRouter, WebSocket, WebSocketDisconnect, status
from starlette.concurrency import run_in_threadpool

from backend.app.access import close_live, open_live, viewable_session
from backend.app.context import AppContext
from backend.app.deps import COOKIE_NAME, Principal, authenticate

router = APIRouter(tags=["live"])


def _check(ctx: AppContext, ws: WebSocket, session_id: uuid.UUID) -> Principal | str:
    origin = ws.headers.get("origin")
    cookie = ws.cookies.get(COOKIE_NAME)
    auth = ws.headers.get("authorization", "")
    bearer = auth[7:] if auth.lower().startswith("bearer ") else None
    if origin is not None and origin.rstrip("/") not in ctx.settings.own_origins():
        return "origin not allowed"
    if bearer is None and cookie is not None and origin is None:
        return "a cookie needs an Origin header"
    with ctx.db.reader() as s:
        p = authenticate(ctx, s, bearer or cookie)
        if p is None:
            return "not authenticated"
        if viewable_session(s, p, session_id) is None:  # the REST rule (and a read scope)
            return "session not found"
    return p


@router.websocket("/sessions/{session_id}/live")
async def live(ws: WebSocket, session_id: uuid.UUID) -> None:
    """JSON messages at ``REHAB_LIVE_RATE_HZ`` (see README: live stream)."""
    ctx: AppContext = ws.app.state.ctx
    who = await run_in_threadpool(_check, ctx, ws, session_id)
    if isinstance(who, str):
        await ws.close(code=status.WS_1008_POLICY_VIOLATION, reason=who)
        return
    if not open_live(ctx, who):
        await ws.close(code=status.WS_1008_POLICY_VIOLATION, reason="too many live streams")
        return
    try:
        await _stream(ctx, ws, session_id)
    finally:
        close_live(ctx, who)


async def _stream(ctx: AppContext, ws: WebSocket, session_id: uuid.UUID) -> None:
    await ws.accept()
    client = ctx.live.subscribe(session_id)

    async def send() -> None:
        while True:
            msg = await client.queue.get()
            await ws.send_text(msg)

    async def receive() -> None:
        while True:
            await ws.receive_text()  # viewers send nothing; a close ends the stream

    sender = asyncio.create_task(send())
    receiver = asyncio.create_task(receive())
    try:
        await asyncio.wait({sender, receiver}, return_when=asyncio.FIRST_COMPLETED)
    finally:
        ctx.live.unsubscribe(client)
        for t in (sender, receiver):
            t.cancel()
            with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, Exception):
                await t
