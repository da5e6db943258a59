"""Layer: protocol codec (pure). Float ↔ unsigned-integer scaling of the MIT-mode fields.

u = int((x − x_min)·(2ⁿ − 1)/(x_max − x_min)),  x = u·(x_max − x_min)/(2ⁿ − 1) + x_min.
``int`` truncates, so a decoded value is at most one quantum (span/(2ⁿ − 1)) below the input.
"""

from __future__ import annotations

import math

from hardware.ak70_10._errors import NonFiniteValueError
from hardware.ak70_10._models import Range

__all__ = ["clamp", "float_to_uint", "quantum", "uint_to_float"]


def quantum(rng: Range, bits: int) -> float:
    """The step between two adjacent codes of an ``bits``-bit field on ``rng``."""
    return rng.span / ((1 << bits) - 1)


def clamp(x: float, rng: Range, *, name: str = "value") -> tuple[float, bool]:
    """``x`` limited to ``rng`` and whether it was changed.

    Raises:
        NonFiniteValueError: ``x`` is NaN or infinite (never clamped into range silently).
    """
    if not math.isfinite(x):
        raise NonFiniteValueError(f"{name} must be finite, got {x!r}")
    if x < rng.min_value:
        return rng.min_value, True
    if x > rng.max_value:
        return rng.max_value, True
    return x, False


def float_to_uint(x: float, rng: Range, bits: int) -> int:
    """Encode ``x`` (already inside ``rng``) as an unsigned ``bits``-bit integer.

    Raises:
        NonFiniteValueError: ``x`` is NaN or infinite.
        ValueError: ``x`` is outside ``rng`` (clamp first, and report it).
    """
    if not math.isfinite(x):
        raise NonFiniteValueError(f"cannot encode non-finite value {x!r}")
    if not rng.contains(x):
        raise ValueError(f"{x!r} outside [{rng.min_value}, {rng.max_value}]: clamp first")
    top = (1 << bits) - 1
    u = int((x - rng.min_value) * top / rng.span)
    return min(max(u, 0), top)


def uint_to_float(u: int, rng: Range, bits: int) -> float:
    """Decode an unsigned ``bits``-bit integer onto ``rng``.

    Raises:
        ValueError: ``u`` does not fit in ``bits`` bits.
    """
    top = (1 << bits) - 1
    if not 0 <= u <= top:
        raise ValueError(f"code {u} does not fit in {bits} bits")
    return u * rng.span / top + rng.min_value
