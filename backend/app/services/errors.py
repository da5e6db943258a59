"""The shared services' exceptions (layer: backend app, below the routes).

:mod:`backend.app.api.errors` answers each with its HTTP status; the 3D view shows its message.
"""

from __future__ import annotations

from collections.abc import Sequence

from backend.app.schemas.stiffness import ViolationOut

__all__ = ["InfeasiblePrescriptionError", "InvalidInputError", "NotPermittedError"]


class NotPermittedError(Exception):
    """The caller's role or API-token scope may not do this (403)."""


class InvalidInputError(ValueError):
    """The input cannot be used as given; the message says why (422)."""


class InfeasiblePrescriptionError(Exception):
    """A prescription that breaks a limit where only a feasible one may go (409); nothing was
    written.

    Attributes:
        message: what was refused, for a person.
        violations: every limit the prescription breaks.
    """

    def __init__(self, message: str, violations: Sequence[ViolationOut]) -> None:
        super().__init__(message)
        self.message = message
        self.violations = tuple(violations)
