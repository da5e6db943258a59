"""Layer: protocol codec (pure). Exceptions raised by the AK-series MIT-mode codec."""

from __future__ import annotations

__all__ = ["CodecError", "MalformedFrameError", "NonFiniteValueError"]


class CodecError(ValueError):
    """Base class of every codec error (a ``ValueError``: the input was bad)."""


class NonFiniteValueError(CodecError):
    """A NaN or infinite value was given to an encoder; it is never encoded."""


class MalformedFrameError(CodecError):
    """A received frame cannot be decoded (wrong length, special frame, ...)."""
