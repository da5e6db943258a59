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
    "LoginLimiter",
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
    """Too many login attempts for this user name or client; retry after ``retry_after_s``."""

    def __init__(self, retry_after_s: float) -> None:
        super().__init__(f"too many login attempts: retry in {retry_after_s:.0f} s")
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


class LoginLimiter:
    """A sliding one-minute window of attempts per key (user name, and client address)."""

    def __init__(self, per_minute: int) -> None:
        self._per_minute = per_minute
        self._attempts: dict[str, collections.deque[float]] = {}
        self._lock = threading.Lock()

    def hit(self, *keys: str) -> None:
        """Count one attempt under every key.

        Raises:
            TooManyAttemptsError: one of the keys is over its budget (the attempt is not counted).
        """
        now = time.monotonic()
        with self._lock:
            if len(self._attempts) > 100_000:
                self._attempts.clear()
            for key in keys:
                q = self._attempts.setdefault(key, collections.deque())
                while q and q[0] < now - 60.0:
                    q.popleft()
                if len(q) >= self._per_minute:
                    raise TooManyAttemptsError(60.0 - (now - q[0]))
            for key in keys:
                self._attempts[key].append(now)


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
