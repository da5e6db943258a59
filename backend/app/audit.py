"""The audit log: append-only entries written in the caller's transaction (layer: backend app).

Entries say who, when, what, which patient, from → to and the outcome; never a password, a
token or a free-text note (notes are recorded as "changed").
"""

from __future__ import annotations

import logging
import uuid
from typing import Any

from sqlalchemy.orm import Session

from backend.app.db.models import AuditEntry

__all__ = ["record"]

_log = logging.getLogger("backend.app.audit")


def record(
    db: Session,
    *,
    actor_id: uuid.UUID | None,
    actor: str,
    action: str,
    outcome: str = "ok",
    patient_id: uuid.UUID | None = None,
    target: str | None = None,
    from_value: dict[str, Any] | None = None,
    to_value: dict[str, Any] | None = None,
) -> None:
    """Add an audit entry to ``db``'s transaction (committed with the change it describes)."""
    db.add(
        AuditEntry(
            actor_id=actor_id,
            actor=actor,
            action=action,
            outcome=outcome,
            patient_id=patient_id,
            target=target,
            from_value=from_value,
            to_value=to_value,
        )
    )
    _log.info("audit: %s %s %s patient=%s target=%s", actor, action, outcome, patient_id, target)
