"""Which logged-in principal is behind each viewer connection (layer: backend viewer).

The proxy authenticates a browser's websocket, then opens its own upstream websocket to the
loopback viser server carrying a one-time random token in a header. The viser side reads the
header when the connection opens and binds viser's client id to the principal; every control
callback asks :meth:`ConnectionRegistry.principal_of` who clicked. A connection to the loopback
port without a live token (another local process, a browser page that found the port) is bound
to nobody and is closed by the viewer.
"""

from __future__ import annotations

import secrets
import threading
from dataclasses import dataclass

#: Header the proxy sets on its upstream websocket (lower case, as HTTP headers compare).
TOKEN_HEADER = "x-rehab-viewer-connection"


@dataclass(frozen=True, slots=True)
class _Entry:
    principal: object


class ConnectionRegistry:
    """Thread-safe token -> principal and viser client id -> principal maps.

    Principals are whatever the service's ``authenticate`` returns (opaque here).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._by_token: dict[str, _Entry] = {}
        self._by_client: dict[int, _Entry] = {}
        self._client_of_token: dict[str, int] = {}

    def open(self, principal: object) -> str:
        """Register a proxied connection for ``principal``; returns its one-time token."""
        token = secrets.token_urlsafe(32)
        with self._lock:
            self._by_token[token] = _Entry(principal)
        return token

    def close(self, token: str) -> None:
        """Forget a proxied connection (and its viser client binding)."""
        with self._lock:
            self._by_token.pop(token, None)
            client_id = self._client_of_token.pop(token, None)
            if client_id is not None:
                self._by_client.pop(client_id, None)

    def bind(self, token: str | None, client_id: int) -> object | None:
        """Bind viser's ``client_id`` to the token's principal; None if the token is unknown.

        A token binds once: a second connection presenting it is refused.
        """
        if token is None:
            return None
        with self._lock:
            entry = self._by_token.get(token)
            if entry is None or token in self._client_of_token:
                return None
            self._client_of_token[token] = client_id
            self._by_client[client_id] = entry
            return entry.principal

    def unbind(self, client_id: int) -> None:
        """Forget viser's ``client_id`` (it disconnected)."""
        with self._lock:
            self._by_client.pop(client_id, None)
            for token, cid in list(self._client_of_token.items()):
                if cid == client_id:
                    del self._client_of_token[token]

    def principal_of(self, client_id: int | None) -> object | None:
        """The principal behind viser's ``client_id``, or None."""
        if client_id is None:
            return None
        with self._lock:
            entry = self._by_client.get(client_id)
        return None if entry is None else entry.principal

    def __len__(self) -> int:
        with self._lock:
            return len(self._by_token)
