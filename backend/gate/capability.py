"""The e-stop capability: who may stop the arm through the gate (layer: backend gate).

A JWT (HS256, PyJWT) with the audience ``rehab-estop``, the user's id and name and an expiry,
signed with the gate key (derived from the service's secret key, so that a restart of the
service does not invalidate the pages' capabilities). Verifying it is a hash over ~200 bytes:
the gate needs no database and no session state. It grants one thing only, stopping the arm
(as the robot-wide e-stop route does for any logged-in user); a log-out does not revoke it
before its expiry (30 min), which is acceptable for a stop and is why it grants nothing else.
"""

from __future__ import annotations

import hashlib
import hmac
import time
import uuid
from dataclasses import dataclass

import jwt

__all__ = [
    "AUDIENCE",
    "CAPABILITY_TTL_S",
    "CapabilityError",
    "EStopHolder",
    "gate_key",
    "issue_capability",
    "verify_capability",
]

AUDIENCE = "rehab-estop"
CAPABILITY_TTL_S = 30 * 60.0
"""Half an hour: the session page fetches a fresh one every 10 minutes; a log-out or a
deactivation lets the last one run out within this time (it only ever stops the arm)."""
_ALGORITHM = "HS256"
MAX_TOKEN_BYTES = 1024


class CapabilityError(ValueError):
    """The capability is missing, malformed, expired, for another audience or forged."""


@dataclass(frozen=True, slots=True)
class EStopHolder:
    """Who a verified capability names."""

    user_id: uuid.UUID
    username: str


def gate_key(secret_key: str) -> bytes:
    """The gate's signing key, derived from the service's secret key (never the key itself:
    a gate token cannot be used as a log-in token, nor the other way round)."""
    return hmac.new(secret_key.encode(), b"rehab e-stop gate v1", hashlib.sha256).digest()


def issue_capability(
    key: bytes, *, user_id: uuid.UUID, username: str, ttl_s: float = CAPABILITY_TTL_S
) -> str:
    now = int(time.time())
    claims = {
        "aud": AUDIENCE,
        "sub": str(user_id),
        "name": username,
        "iat": now,
        "exp": now + int(ttl_s),
    }
    return jwt.encode(claims, key, algorithm=_ALGORITHM)


def verify_capability(key: bytes, token: str) -> EStopHolder:
    """The holder the capability names.

    Raises:
        CapabilityError: not a valid, unexpired e-stop capability signed with ``key``.
    """
    if not token or len(token) > MAX_TOKEN_BYTES:
        raise CapabilityError("no e-stop capability")
    try:
        claims = jwt.decode(
            token,
            key,
            algorithms=[_ALGORITHM],
            audience=AUDIENCE,
            options={"require": ["aud", "sub", "exp"]},
        )
        return EStopHolder(uuid.UUID(str(claims["sub"])), str(claims.get("name", "")))
    except (jwt.PyJWTError, ValueError, KeyError) as exc:
        raise CapabilityError(f"not a valid e-stop capability ({type(exc).__name__})") from exc
