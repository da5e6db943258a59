"""Passwords, tokens and login throttling (layer: backend app).

- Passwords: Argon2id (argon2-cffi). Unknown users are checked against a dummy hash so the
  answer time does not say which accounts exist; hashes with old parameters are re-hashed on
  login. A verify costs ~170 ms and 64 MiB: at most ``max_concurrent_verifies`` run at once.
- Access tokens: short-lived HS256 JWTs whose ``jti`` is a row of ``auth_sessions`` (revoking
  the row revokes the token). The browser gets the same token in an HttpOnly, SameSite=strict
  cookie.
- API tokens for scripts: random, shown once, stored as SHA-256, revocable, scoped.
"""

from __future__ import annotations

import collections
import datetime as dt
import hashlib
import secrets
import threading
import time
import uuid
from dataclasses import dataclass
from typing import Any

import jwt
from argon2 import PasswordHasher, Type
from argon2.exceptions import InvalidHashError, VerificationError, VerifyMismatchError

__all__ = [
    "API_TOKEN_PREFIX",
    "ClientBudget",
    "LoginThrottle",
    "Passwords",
    "TokenError",
    "TooBusyError",
    "TooManyAttemptsError",
    "decode_access_token",
    "hash_api_token",
    "make_access_token",
    "new_api_token",
]

API_TOKEN_PREFIX = "rst_"
_ALGORITHM = "HS256"


class TooManyAttemptsError(Exception):
    """Too many attempts from this client; retry after ``retry_after_s``."""

    def __init__(self, retry_after_s: float) -> None:
        super().__init__(f"too many attempts: retry in {max(1.0, retry_after_s):.0f} s")
        self.retry_after_s = retry_after_s


class TooBusyError(Exception):
    """Every password-verify slot stayed busy."""


class TokenError(Exception):
    """A token is malformed, expired or signed with another key."""


class Passwords:
    """Argon2id hashing with a dummy hash and a cap on concurrent verifies."""

    def __init__(self, *, time_cost: int, memory_kib: int, max_concurrent: int) -> None:
        self._hasher = PasswordHasher(
            time_cost=time_cost, memory_cost=memory_kib, parallelism=1, type=Type.ID
        )
        self._slots = threading.BoundedSemaphore(max_concurrent)
        self._dummy = self._hasher.hash(secrets.token_urlsafe(16))

    def hash(self, password: str) -> str:
        """An Argon2id hash of ``password``."""
        with self._slot():
            return self._hasher.hash(password)

    def verify(self, stored_hash: str | None, password: str) -> tuple[bool, str | None]:
        """Check ``password``; ``stored_hash`` None (unknown user) checks the dummy hash.

        Returns:
            (ok, new_hash): new_hash is a re-hash when the stored parameters are outdated.
        """
        with self._slot():
            try:
                self._hasher.verify(stored_hash or self._dummy, password)
            except (VerifyMismatchError, VerificationError, InvalidHashError):
                return False, None
            if stored_hash is None:
                return False, None
            if self._hasher.check_needs_rehash(stored_hash):
                return True, self._hasher.hash(password)
            return True, None

    def _slot(self) -> Any:
        if not self._slots.acquire(timeout=10.0):
            raise TooBusyError("the server is busy checking passwords: try again")
        return _Release(self._slots)


class _Release:
    def __init__(self, sem: threading.BoundedSemaphore) -> None:
        self._sem = sem

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        self._sem.release()


@dataclass
class _Backoff:
    failures: int = 0
    last_s: float = 0.0


class LoginThrottle:
    """Failed log-ins slow their own source down, never somebody else.

    - Per (account, client): ``free_failures`` failures cost nothing; from then on the next
      attempt from that client for that account waits 2 s, then 4 s, 8 s ... up to
      ``max_wait_s``, doubling with each further failure. A success clears it; a quiet
      minute forgives one failure.
    - Per client (all accounts, against spraying): the same with ``4 * free_failures``.
    - Globally: when more than ``global_failures_per_minute`` failures arrived in the last
      minute, a client that has failures of its own must wait ``global_wait_s`` between
      attempts; a client without failures is not held back.

    A known account's name therefore never locks its owner out: the counters that grow are
    the attacker's own (account, client) and client entries. The client is the peer address
    (uvicorn replaces it by ``X-Forwarded-For`` only from ``REHAB_TRUSTED_PROXIES``).

    Written here rather than taken from a library: the rate limiters installed (``limits``-
    style fixed windows, pyrate-limiter's buckets) count attempts per key, which is exactly the
    lock-out finding 4 of issue 15 was about; this is exponential back-off on *failures* per
    (account, client) with a global cap that spares clean clients, ~80 lines with tests.
    """

    def __init__(
        self,
        *,
        free_failures: int,
        global_failures_per_minute: int,
        max_wait_s: float = 900.0,
        global_wait_s: float = 5.0,
        max_entries: int = 100_000,
    ) -> None:
        self.free_failures = free_failures
        self.global_failures_per_minute = global_failures_per_minute
        self.max_wait_s = max_wait_s
        self.global_wait_s = global_wait_s
        self.max_entries = max_entries
        self._pairs: dict[tuple[str, str], _Backoff] = {}
        self._clients: dict[str, _Backoff] = {}
        self._recent: collections.deque[float] = collections.deque()
        self._lock = threading.Lock()

    def _wait_s(self, b: _Backoff | None, free: int, now: float) -> float:
        if b is None:
            return 0.0
        forgiven = int((now - b.last_s) // 60.0)
        over = b.failures - forgiven - free + 1
        if over <= 0:
            return 0.0
        return max(0.0, b.last_s + min(self.max_wait_s, 2.0**over) - now)

    def check(self, account: str, client: str, *, now: float | None = None) -> None:
        """Before verifying a password.

        Raises:
            TooManyAttemptsError: this client must wait (``retry_after_s``) for this account.
        """
        now = time.monotonic() if now is None else now
        key = (account.lower(), client)
        with self._lock:
            pair, cl = self._pairs.get(key), self._clients.get(client)
            wait = max(
                self._wait_s(pair, self.free_failures, now),
                self._wait_s(cl, 4 * self.free_failures, now),
            )
            while self._recent and self._recent[0] < now - 60.0:
                self._recent.popleft()
            if cl is not None and len(self._recent) > self.global_failures_per_minute:
                wait = max(wait, cl.last_s + self.global_wait_s - now)
        if wait > 0:
            raise TooManyAttemptsError(wait)

    def failed(self, account: str, client: str, *, now: float | None = None) -> None:
        """Count a failed log-in of ``client`` for ``account``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if len(self._pairs) > self.max_entries or len(self._clients) > self.max_entries:
                self._evict(now)
            pair = self._pairs.setdefault((account.lower(), client), _Backoff())
            cl = self._clients.setdefault(client, _Backoff())
            for b in (pair, cl):
                b.failures = max(0, b.failures - int((now - b.last_s) // 60.0)) + 1
                b.last_s = now
            self._recent.append(now)

    def succeeded(self, account: str, client: str) -> None:
        """A correct password: this client's counters for the account are cleared."""
        with self._lock:
            self._pairs.pop((account.lower(), client), None)

    def _evict(self, now: float) -> None:
        # Entries quiet for the longest wait are forgotten first; if all are fresh (a flood
        # from many addresses), everything goes: memory stays bounded.
        self._pairs = {k: b for k, b in self._pairs.items() if now - b.last_s <= self.max_wait_s}
        self._clients = {
            k: b for k, b in self._clients.items() if now - b.last_s <= self.max_wait_s
        }
        if len(self._pairs) > self.max_entries or len(self._clients) > self.max_entries:
            self._pairs.clear()
            self._clients.clear()


class ClientBudget:
    """Requests per client and minute (sliding window), and requests in progress per client:
    bounds what anonymous clients can make the public stiffness calculator do."""

    def __init__(self, *, per_minute: int, per_client: int, max_clients: int = 100_000) -> None:
        self.per_minute = per_minute
        self.per_client = per_client
        self.max_clients = max_clients
        self._hits: dict[str, collections.deque[float]] = {}
        self._busy: dict[str, int] = {}
        self._lock = threading.Lock()

    def hit(self, client: str, *, now: float | None = None) -> None:
        """Count one request of ``client``.

        Raises:
            TooManyAttemptsError: over its budget for this minute.
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            if len(self._hits) > self.max_clients:
                self._hits.clear()
            q = self._hits.setdefault(client, collections.deque())
            while q and q[0] < now - 60.0:
                q.popleft()
            if len(q) >= self.per_minute:
                raise TooManyAttemptsError(60.0 - (now - q[0]))
            q.append(now)

    def enter(self, client: str) -> bool:
        """Start one request of ``client``; False when it has ``per_client`` in progress."""
        with self._lock:
            if self._busy.get(client, 0) >= self.per_client:
                return False
            self._busy[client] = self._busy.get(client, 0) + 1
            return True

    def leave(self, client: str) -> None:
        """End a request :meth:`enter` started."""
        with self._lock:
            n = self._busy.get(client, 0) - 1
            if n <= 0:
                self._busy.pop(client, None)
            else:
                self._busy[client] = n


@dataclass(frozen=True, slots=True)
class AccessClaims:
    """What an access token says."""

    user_id: uuid.UUID
    jti: str
    expires_at: dt.datetime


def make_access_token(secret: str, *, user_id: uuid.UUID, jti: str, expires_at: dt.datetime) -> str:
    """A signed access token."""
    payload = {
        "sub": str(user_id),
        "jti": jti,
        "exp": int(expires_at.timestamp()),
        "iat": int(time.time()),
        "typ": "access",
    }
    return jwt.encode(payload, secret, algorithm=_ALGORITHM)


def decode_access_token(secret: str, token: str) -> AccessClaims:
    """The claims of a valid access token.

    Raises:
        TokenError: malformed, expired, or not ours.
    """
    try:
        p = jwt.decode(
            token,
            secret,
            algorithms=[_ALGORITHM],
            options={"require": ["sub", "jti", "exp"]},
        )
        if p.get("typ") != "access":
            raise TokenError("not an access token")
        return AccessClaims(
            user_id=uuid.UUID(str(p["sub"])),
            jti=str(p["jti"]),
            expires_at=dt.datetime.fromtimestamp(int(p["exp"]), dt.UTC),
        )
    except (jwt.PyJWTError, ValueError, TypeError) as exc:
        raise TokenError(f"invalid token: {exc}") from exc


def new_api_token() -> str:
    """A new random API token (shown to its owner once)."""
    return API_TOKEN_PREFIX + secrets.token_urlsafe(32)


def hash_api_token(token: str) -> str:
    """The stored form of an API token (it is random and long: a fast hash suffices)."""
    return hashlib.sha256(token.encode()).hexdigest()
