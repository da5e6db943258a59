"""The audit log: append-only entries written in the caller's transaction (layer: backend app).

Entries say who, when, what, which patient, from → to and the outcome; never a password, a
token or a free-text note (notes are recorded as "changed").
"""

from __future__ import annotations

import logging
import uuid
from typing import Any, Required, TypedDict, Unpack

from sqlalchemy.orm import Session

from backend.app.db import Database
from backend.app.db.models import AuditEntry
from backend.app.principals import Principal

__all__ = ["Entry", "record", "record_by", "record_now"]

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


class Entry(TypedDict, total=False):
    """What an entry says besides who made it (the keywords of :func:`record`)."""

    action: Required[str]
    outcome: str
    patient_id: uuid.UUID | None
    target: str | None
    from_value: dict[str, Any] | None
    to_value: dict[str, Any] | None


def record_by(db: Session, p: Principal, **entry: Unpack[Entry]) -> None:
    """:func:`record` with the authenticated caller ``p`` as the actor."""
    record(db, actor_id=p.user_id, actor=p.username, **entry)


def record_now(database: Database, p: Principal, **entry: Unpack[Entry]) -> None:
    """:func:`record_by` in a write transaction of its own (an export, which writes nothing
    else, or an action whose own writes are made elsewhere)."""
    with database.writer() as s:
        record_by(s, p, **entry)
