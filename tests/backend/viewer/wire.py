"""A wire-level fake browser for the viewer's websocket (layer: tests of the backend viewer,
also used by the viewer benchmarks; not part of the runtime package).

It speaks viser's protocol directly: frames from the server are
``[u64 msgpack size][u64 zstd size][zstd(msgpack {"messages": [...], "timestampSec": t})]``
followed by raw binary buffers (numpy arrays, referenced by placeholder dicts and left
undecoded here); messages to the server are plain msgpack dicts with a ``"type"`` key.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any

import msgspec
import viser
import websockets.asyncio.client
import zstandard
from websockets.typing import Origin, Subprotocol

Message = dict[str, Any]

_zstd = zstandard.ZstdDecompressor()


def decode_frame(frame: bytes) -> tuple[float, list[Message]]:
    """(the server's ``time.perf_counter()`` at send, the messages) of one server frame."""
    size = int.from_bytes(frame[0:8], "little")
    compressed = int.from_bytes(frame[8:16], "little")
    inner = _zstd.decompress(frame[16 : 16 + compressed], max_output_size=size)
    payload = msgspec.msgpack.decode(inner)
    return float(payload["timestampSec"]), list(payload["messages"])


class FakeViewer:
    """One fake browser connected to ``url`` (``ws://host:port/viewer/view``).

    Args:
        url: the websocket URL.
        cookie: a ``Cookie`` header value, or None.
        origin: the ``Origin`` header, or None.
    """

    def __init__(self, url: str, *, cookie: str | None = None, origin: str | None = None):
        self.url = url
        self.cookie = cookie
        self.origin = origin
        self.messages: list[Message] = []
        self.frames = 0
        self.on_frame: Callable[[float, float, list[Message]], None] | None = None
        self._ws: websockets.asyncio.client.ClientConnection | None = None
        self._reader: asyncio.Task[None] | None = None
        self._new = asyncio.Event()

    @property
    def ws(self) -> websockets.asyncio.client.ClientConnection:
        if self._ws is None:
            raise RuntimeError("not connected")
        return self._ws

    async def __aenter__(self) -> FakeViewer:
        headers = {"Cookie": self.cookie} if self.cookie else {}
        self._ws = await websockets.asyncio.client.connect(
            self.url,
            subprotocols=[Subprotocol(f"viser-v{viser.__version__}")],
            additional_headers=headers,
            origin=Origin(self.origin) if self.origin else None,
            compression=None,
            max_size=50 * 1024 * 1024,
            proxy=None,
        )
        self._reader = asyncio.create_task(self._read())
        return self

    async def __aexit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if self._reader is not None:
            self._reader.cancel()
        if self._ws is not None:
            await self._ws.close()

    async def _read(self) -> None:
        try:
            async for frame in self.ws:
                if not isinstance(frame, bytes):
                    continue
                t_recv = time.perf_counter()
                t_sent, messages = decode_frame(frame)
                self.frames += 1
                self.messages.extend(messages)
                if self.on_frame is not None:
                    self.on_frame(t_sent, t_recv, messages)
                self._new.set()
        except websockets.exceptions.ConnectionClosed:
            pass
        finally:
            self._new.set()

    async def closed(self, timeout_s: float = 5.0) -> tuple[int | None, str]:
        """Wait until the server closes; (close code, reason)."""
        await asyncio.wait_for(self.ws.wait_closed(), timeout_s)
        return self.ws.close_code, self.ws.close_reason or ""

    async def send(self, message: Message) -> None:
        """Send one message (a dict with ``"type"``)."""
        await self.ws.send(msgspec.msgpack.encode(message))

    async def send_camera(self) -> None:
        """The first camera message registers the client with viser (as a browser does)."""
        await self.send(
            {
                "type": "ViewerCameraMessage",
                "wxyz": (1.0, 0.0, 0.0, 0.0),
                "position": (0.2, 0.15, 0.8),
                "fov": 0.9,
                "near": 0.01,
                "far": 100.0,
                "image_height": 600,
                "image_width": 800,
                "look_at": (0.2, 0.15, 0.0),
                "up_direction": (0.0, 1.0, 0.0),
            }
        )

    async def wait_for(
        self, predicate: Callable[[Message], bool], timeout_s: float = 5.0, *, start: int = 0
    ) -> Message:
        """The first message (from index ``start``) that satisfies ``predicate``."""
        deadline = time.monotonic() + timeout_s
        index = start
        while True:
            while index < len(self.messages):
                if predicate(self.messages[index]):
                    return self.messages[index]
                index += 1
            remaining = deadline - time.monotonic()
            if remaining <= 0 or (self._reader is not None and self._reader.done()):
                raise TimeoutError("no matching message")
            self._new.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._new.wait(), remaining)

    async def gui_uuid(self, label: str, timeout_s: float = 5.0) -> str:
        """The uuid of the (latest created) GUI element labelled ``label``."""
        msg = await self.wait_for(
            lambda m: (
                m.get("type", "").startswith("Gui")
                and isinstance(m.get("props"), dict)
                and m["props"].get("label") == label
            ),
            timeout_s,
        )
        return str(msg["uuid"])

    async def set_value(self, uuid: str, value: object) -> None:
        """What a browser sends when a control changes (a click is ``value=True``)."""
        await self.send({"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}})
