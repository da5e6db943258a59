"""The sessions' one error (layer: backend app)."""

from __future__ import annotations

__all__ = ["SessionConflictError"]


class SessionConflictError(Exception):
    """The request is not allowed now (409); the message says why, for people."""
