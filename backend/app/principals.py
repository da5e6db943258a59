"""Who is calling: the authenticated principal, its scopes, and the cache of validated
credentials (layer: backend app; below :mod:`backend.app.deps` and :mod:`backend.app.context`,
which both use these values, so neither imports the other for them).
"""

from __future__ import annotations

import datetime as dt
import enum
import hashlib
import threading
import time
import uuid
from dataclasses import dataclass

from backend.app.db.models import Role, utcnow

__all__ = ["Principal", "PrincipalCache", "Scope", "Via", "may_control"]


class Scope(enum.StrEnum):
    """What an API token may do (a password login may do everything its role may)."""

    READ = "read"
    WRITE = "write"
    CONTROL = "control"


class Via(enum.StrEnum):
    """How the caller authenticated."""

    PASSWORD = "password"
    API_TOKEN = "api_token"


@dataclass(frozen=True, slots=True)
class Principal:
    """The authenticated caller."""

    user_id: uuid.UUID
    username: str
    role: Role
    via: Via
    credential_id: str
    """The auth session's jti or the API token's id (the control lease is bound to it)."""
    scopes: frozenset[Scope]
    password_change_required: bool = False
    """The user must choose a new password before anything else (see ``User``)."""


def may_control(p: Principal) -> bool:
    """``p`` may drive the robot: a therapist whose credential has the control scope."""
    return p.role is Role.THERAPIST and Scope.CONTROL in p.scopes and not p.password_change_required


class PrincipalCache:
    """Credentials validated in the last ``ttl_s`` seconds, so a request does not read its
    token's rows again (two queries that were a third of a short request's time).

    An entry is current only while the database's ``credentials_version`` is the one it was
    read under: any change to users, auth sessions or API tokens in this process (log-out,
    revocation, deactivation, a role change) makes every entry stale at once. ``ttl_s`` bounds
    how long a change made by another process (another service instance on the same
    PostgreSQL) can go unseen. Keys are SHA-256 digests; the tokens themselves are not kept.
    """

    def __init__(self, ttl_s: float = 2.0, max_entries: int = 4096) -> None:
        self.ttl_s = ttl_s
        self.max_entries = max_entries
        self._entries: dict[bytes, tuple[Principal, float, int]] = {}
        self._lock = threading.Lock()

    @staticmethod
    def key(token: str) -> bytes:
        return hashlib.sha256(token.encode()).digest()

    def get(self, key: bytes, version: int) -> Principal | None:
        """The cached principal, or None (not cached, expired, or read under another version)."""
        hit = self._entries.get(key)
        if hit is None:
            return None
        principal, valid_until_s, read_version = hit
        if read_version != version or time.monotonic() >= valid_until_s:
            return None
        return principal

    def put(self, key: bytes, principal: Principal, version: int, expires_at: dt.datetime) -> None:
        """Keep ``principal`` (read under ``version``) until the TTL or its credential's expiry,
        whichever comes first."""
        left_s = (expires_at - utcnow()).total_seconds()
        valid_until_s = time.monotonic() + min(self.ttl_s, left_s)
        with self._lock:
            if len(self._entries) >= self.max_entries:
                self._entries.clear()
            self._entries[key] = (principal, valid_until_s, version)
