"""Sessions nobody started: ended, never left behind ``created`` (layer: backend app).

A ``created`` session holds nothing (no lease, no recording) until it is calibrated. One is
ended by the service, with its reason in ``end_reason`` and a session event:

- when a new session is created for the same patient (the new one replaces it);
- when the service starts (no page can be working on one across a restart);
- when it has been idle for ``created_session_timeout_s`` (the pump checks now and then).

The session that is being calibrated right now (it holds the robot) is never ended.
"""

from __future__ import annotations

import datetime as dt
import logging
import uuid

from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.db import Database
from backend.app.db.models import SessionEvent, SessionState, TherapySession, utcnow

__all__ = ["end_created", "end_idle_created"]

_log = logging.getLogger(__name__)


def end_created(
    s: Session,
    *,
    reason: str,
    patient_id: uuid.UUID | None = None,
    created_before: dt.datetime | None = None,
    keep: frozenset[uuid.UUID] = frozenset(),
    actor: str = "system",
    actor_id: uuid.UUID | None = None,
) -> list[uuid.UUID]:
    """End the ``created`` sessions (of ``patient_id``; created before ``created_before``),
    all but those in ``keep``, in ``s``; returns their ids."""
    q = select(TherapySession).where(TherapySession.state == SessionState.CREATED)
    if patient_id is not None:
        q = q.where(TherapySession.patient_id == patient_id)
    if created_before is not None:
        q = q.where(TherapySession.created_at < created_before)
    ended: list[uuid.UUID] = []
    for row in s.scalars(q).all():
        if row.id in keep:
            continue
        row.state = SessionState.ENDED
        row.ended_at = utcnow()
        row.end_reason = reason[:500]
        s.add(
            SessionEvent(
                session_id=row.id,
                source="service",
                kind="end",
                message=f"created → ended by {actor}: {reason}",
            )
        )
        audit.record(
            s,
            actor_id=actor_id,
            actor=actor,
            action="session.end",
            patient_id=row.patient_id,
            target=f"session {row.id}",
            from_value={"state": str(SessionState.CREATED)},
            to_value={"state": str(SessionState.ENDED), "reason": reason[:200]},
        )
        ended.append(row.id)
    return ended


def end_idle_created(
    db: Database, *, reason: str, idle_s: float | None, keep: frozenset[uuid.UUID] = frozenset()
) -> int:
    """End the ``created`` sessions idle for more than ``idle_s`` (None: every one) but
    ``keep``; returns how many."""
    before = None if idle_s is None else utcnow() - dt.timedelta(seconds=idle_s)
    with db.writer() as s:
        n = len(end_created(s, reason=reason, created_before=before, keep=keep))
    if n:
        _log.info("ended %d session(s) nobody started: %s", n, reason)
    return n
