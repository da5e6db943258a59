"""The domain's exceptions → HTTP answers, in one place (layer: backend app edge).

Route bodies and the shared services (:mod:`backend.app.services`) raise the domain's
exceptions and let them go; the handlers :func:`install_domain_error_handlers` registers answer
each with its status and FastAPI's usual ``{"detail": ...}`` body:

=================================  ======  ===========================================
exception                          status  ``detail``
=================================  ======  ===========================================
``NotPermittedError``              403     its message
``SessionConflictError``           409     its message
``ValidationConflictError``        409     its message
``InfeasiblePrescriptionError``    409     ``{"message": ..., "violations": [...]}``
``NoMovementError``                409     ``no outcome measures: ... (run an exercise first)``
``InvalidInputError``              422     its message
``RobotUnavailableError``          503     its message
``ReportUnavailableError``         503     its message
=================================  ======  ===========================================

:func:`message_of` says the same for a person in one line (the 3D view's panel).
"""

from __future__ import annotations

from fastapi import FastAPI, HTTPException, Request, status
from fastapi.responses import JSONResponse

from backend.app.outcome_measures import NoMovementError
from backend.app.report import ReportUnavailableError
from backend.app.robot import RobotUnavailableError
from backend.app.services.errors import (
    InfeasiblePrescriptionError,
    InvalidInputError,
    NotPermittedError,
)
from backend.app.sessions import SessionConflictError
from backend.app.validation_runs import ValidationConflictError

__all__ = ["DOMAIN_ERRORS", "detail_of", "install_domain_error_handlers", "message_of"]

DOMAIN_ERRORS: dict[type[Exception], int] = {
    NotPermittedError: status.HTTP_403_FORBIDDEN,
    SessionConflictError: status.HTTP_409_CONFLICT,
    ValidationConflictError: status.HTTP_409_CONFLICT,
    InfeasiblePrescriptionError: status.HTTP_409_CONFLICT,
    NoMovementError: status.HTTP_409_CONFLICT,
    InvalidInputError: status.HTTP_422_UNPROCESSABLE_CONTENT,
    RobotUnavailableError: status.HTTP_503_SERVICE_UNAVAILABLE,
    ReportUnavailableError: status.HTTP_503_SERVICE_UNAVAILABLE,
}
"""Each domain exception and its HTTP status."""


def detail_of(exc: Exception) -> object:
    """The ``detail`` of the answer to ``exc``."""
    if isinstance(exc, InfeasiblePrescriptionError):
        return {"message": exc.message, "violations": [v.model_dump() for v in exc.violations]}
    if isinstance(exc, NoMovementError):
        return f"no outcome measures: {exc} (run an exercise first)"
    if isinstance(exc, HTTPException):
        return exc.detail
    return str(exc)


def message_of(exc: Exception) -> str:
    """``exc`` (a domain exception or an HTTPException) as one line for a person."""
    detail = detail_of(exc)
    if isinstance(detail, dict):
        text = str(detail.get("message", ""))
        violations = detail.get("violations") or []
        msgs = [str(v.get("message", v)) for v in violations if isinstance(v, dict)]
        return "; ".join([text, *msgs]) if msgs else text
    return str(detail)


async def _answer(_request: Request, exc: Exception) -> JSONResponse:
    code = next(c for t, c in DOMAIN_ERRORS.items() if isinstance(exc, t))
    return JSONResponse(status_code=code, content={"detail": detail_of(exc)})


def install_domain_error_handlers(app: FastAPI) -> None:
    """Answer every exception of :data:`DOMAIN_ERRORS` with its status on ``app``."""
    for exc_type in DOMAIN_ERRORS:
        app.add_exception_handler(exc_type, _answer)
