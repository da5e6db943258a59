"""The gate's ASGI app and its process (layer: backend gate).

Routes (under ``prefix``, default ``/gate``):

* ``POST {prefix}/estop``: the body is an e-stop capability (text, at most 1 KiB; or an
  ``Authorization: Bearer`` header). Valid: the control process's e-stop flag is set (the
  loop goes safe and latches the e-stop at its next cycle start) and the answer is 200
  ``{"stopped": true}``. Else 401 with the reason, 413 for a larger body, 403 for a browser
  request from an origin not allowed. A text body keeps a browser's cross-port request
  "simple" (no CORS preflight); allowed origins get ``Access-Control-Allow-Origin``.
* ``GET {prefix}/health``: 200 while the gate runs.

A raw ASGI callable on uvicorn (the service's own server library) rather than FastAPI: the
gate's one job must cost as little as possible per request, so that a flood of the gate
itself is cheap to absorb; there is nothing to validate beyond a token.
"""

from __future__ import annotations

import contextlib
import json
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from typing import Any, Protocol

from backend.gate.capability import MAX_TOKEN_BYTES, CapabilityError, verify_capability

__all__ = ["PROCESS_NAME", "GateApp", "GateConfig", "StopFlag", "gate_main"]

_log = logging.getLogger(__name__)

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]


class StopFlag(Protocol):
    """The control process's e-stop flag (a ``multiprocessing`` event)."""

    def set(self) -> None: ...


@dataclass(frozen=True, slots=True)
class GateConfig:
    """Where the gate listens and whom it lets through.

    Attributes:
        host / port: the listening address.
        key: the capability key (:func:`backend.gate.capability.gate_key`).
        allowed_origins: browser origins that may call it (``scheme://host[:port]``).
        prefix: the path prefix (behind a proxy, the path it routes to the gate).
        nice: the niceness the process asks for (below 0 needs CAP_SYS_NICE; refused: it
            runs at normal priority and says so in its log).
        max_connections: concurrent connections beyond this are answered 503 at once.
    """

    host: str
    port: int
    key: bytes
    allowed_origins: tuple[str, ...]
    prefix: str = "/gate"
    nice: int = 0
    max_connections: int = 200


class GateApp:
    """The ASGI app (see the module docstring). ``on_stop`` is called after the flag is set
    with the holder's name and when (monotonic s)."""

    def __init__(
        self,
        cfg: GateConfig,
        flag: StopFlag,
        *,
        on_stop: Callable[[str, float], None] | None = None,
    ) -> None:
        self._cfg = cfg
        self._flag = flag
        self._on_stop = on_stop
        self._estop_path = cfg.prefix.rstrip("/") + "/estop"
        self._health_path = cfg.prefix.rstrip("/") + "/health"
        self._origins = frozenset(o.rstrip("/").encode() for o in cfg.allowed_origins)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return
        headers = dict(scope.get("headers") or [])
        origin: bytes | None = headers.get(b"origin")
        cors: list[tuple[bytes, bytes]] = []
        if origin is not None:
            if origin not in self._origins:
                await _answer(send, 403, {"detail": "this origin may not use the e-stop gate"})
                return
            cors = [(b"access-control-allow-origin", origin), (b"vary", b"Origin")]
        path, method = scope["path"], scope["method"]
        if path == self._health_path and method in ("GET", "HEAD"):
            await _answer(send, 200, {"status": "ok"}, cors)
        elif path != self._estop_path:
            await _answer(send, 404, {"detail": "not found"}, cors)
        elif method == "OPTIONS":
            await _answer(
                send,
                204,
                None,
                [
                    *cors,
                    (b"access-control-allow-methods", b"POST"),
                    (b"access-control-allow-headers", b"authorization, content-type"),
                    (b"access-control-max-age", b"600"),
                ],
            )
        elif method != "POST":
            await _answer(send, 405, {"detail": "POST only"}, [*cors, (b"allow", b"POST")])
        else:
            await self._estop(headers, receive, send, cors)

    async def _estop(
        self,
        headers: dict[bytes, bytes],
        receive: Receive,
        send: Send,
        cors: list[tuple[bytes, bytes]],
    ) -> None:
        body = await _read_body(receive, MAX_TOKEN_BYTES)
        if body is None:
            await _answer(send, 413, {"detail": "an e-stop capability is at most 1 KiB"}, cors)
            return
        auth = headers.get(b"authorization", b"")
        token = auth[7:] if auth[:7].lower() == b"bearer " else body
        try:
            holder = verify_capability(self._cfg.key, token.decode("ascii", "replace").strip())
        except CapabilityError as exc:
            await _answer(send, 401, {"detail": f"{exc}: log in again"}, cors)
            return
        t_s = time.monotonic()
        self._flag.set()
        _log.warning("e-stop through the gate by %s", holder.username or holder.user_id)
        if self._on_stop is not None:
            self._on_stop(holder.username, t_s)
        await _answer(send, 200, {"stopped": True}, cors)


async def _read_body(receive: Receive, limit: int) -> bytes | None:
    """The request body, or None once it is longer than ``limit`` (the rest is not read)."""
    chunks: list[bytes] = []
    size = 0
    while True:
        msg = await receive()
        if msg["type"] != "http.request":
            return b"".join(chunks)
        chunk = msg.get("body", b"")
        size += len(chunk)
        if size > limit:
            return None
        chunks.append(chunk)
        if not msg.get("more_body", False):
            return b"".join(chunks)


async def _answer(
    send: Send,
    status: int,
    body: dict[str, Any] | None,
    extra: list[tuple[bytes, bytes]] | None = None,
) -> None:
    payload = b"" if body is None else json.dumps(body).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(payload)).encode()),
        (b"cache-control", b"no-store"),
        (b"x-content-type-options", b"nosniff"),
        *(extra or []),
    ]
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": payload})


def _ask_priority(nice: int) -> str | None:
    """Ask for ``nice``; why it was refused (None: granted or not needed)."""
    try:
        if nice < os.getpriority(os.PRIO_PROCESS, 0):
            os.setpriority(os.PRIO_PROCESS, 0, nice)
    except OSError as exc:
        return f"niceness {nice} refused ({exc}): it runs at normal priority"
    return None


PROCESS_NAME = b"rehab-gate"
"""The gate process's name in ``ps``/``top`` (``/proc/<pid>/comm``), beside the control
process (a plain Python): operators and the tests tell them apart by it."""


def _name_process() -> None:
    import ctypes
    import ctypes.util

    with contextlib.suppress(OSError, AttributeError):  # not Linux: the name is cosmetic
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        libc.prctl(15, ctypes.c_char_p(PROCESS_NAME), 0, 0, 0)  # PR_SET_NAME


def _exit_with_parent() -> None:
    parent = multiprocessing.parent_process()
    if parent is None:
        return

    def watch() -> None:
        parent.join()
        os._exit(0)  # the service is gone: so is its gate (no cleanup to wait for)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def gate_main(cfg: GateConfig, flag: StopFlag, ready: Any = None) -> None:
    """Entry point of the spawned gate process: serve until the service ends.

    ``ready`` (a ``multiprocessing`` event) is set once the socket listens."""
    import uvicorn

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the service stops it, not the terminal
    _name_process()
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s gate %(levelname)s %(message)s")
    _exit_with_parent()
    refused = _ask_priority(cfg.nice)
    if refused is not None:
        _log.warning("e-stop gate: %s", refused)

    class _Server(uvicorn.Server):
        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            if ready is not None and self.started:
                ready.set()

    server = _Server(
        uvicorn.Config(
            GateApp(cfg, flag),
            host=cfg.host,
            port=cfg.port,
            http="httptools",
            lifespan="off",
            access_log=False,
            log_level="warning",
            limit_concurrency=cfg.max_connections,
            timeout_keep_alive=5,
            server_header=False,
            date_header=False,
        )
    )
    server.run()
