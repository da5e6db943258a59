"""The audit log, read-only, for admins (layer: backend app)."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Query
from sqlalchemy import select

from backend.app.db.models import AuditEntry
from backend.app.deps import AdminRead, ReadDb
from backend.app.schemas.clinical import AuditPublic
from backend.app.schemas.common import errors

router = APIRouter(prefix="/audit", tags=["audit"])


@router.get(
    "",
    response_model=list[AuditPublic],
    responses=errors(401, 403, 422),
    summary="Read the audit log (newest first)",
)
def read_audit(
    _p: AdminRead,
    db: ReadDb,
    patient_id: uuid.UUID | None = None,
    action: Annotated[str | None, Query(max_length=64)] = None,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
    offset: Annotated[int, Query(ge=0, le=10_000_000)] = 0,
) -> list[AuditPublic]:
    q = select(AuditEntry).order_by(AuditEntry.id.desc()).limit(limit).offset(offset)
    if patient_id is not None:
        q = q.where(AuditEntry.patient_id == patient_id)
    if action is not None:
        q = q.where(AuditEntry.action == action)
    return [AuditPublic.model_validate(a) for a in db.scalars(q)]
