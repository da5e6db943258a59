"""The printable progress report of a patient (PDF) over a date range (layer: backend app; the
document is :mod:`backend.app.report`). Therapists (their own patients, with their session
notes) and researchers (pseudonymised, without notes); each download is audited."""

from __future__ import annotations

import datetime as dt
import uuid
from typing import Annotated

from fastapi import APIRouter, Query, Response
from fastapi.concurrency import run_in_threadpool
from sqlalchemy import func, select

from backend.app import audit
from backend.app.access import may_read_notes, patient_for
from backend.app.context import AppContext
from backend.app.db.models import TherapySession, utcnow
from backend.app.deps import Clinical, CtxDep
from backend.app.principals import Principal
from backend.app.report import ReportInput, render_pdf, report_html
from backend.app.schemas.common import errors
from backend.app.services.errors import InvalidInputError

router = APIRouter(tags=["reports"])

MAX_RANGE_DAYS = 3660
"""About ten years: a longer range is surely a typing error."""


def _document(
    ctx: AppContext,
    p: Principal,
    patient_id: uuid.UUID,
    date_from: dt.date | None,
    date_to: dt.date | None,
) -> tuple[str, str, dt.date, dt.date]:
    with ctx.db.reader() as db:
        patient = patient_for(ctx, db, p, patient_id)
        today = utcnow().date()
        first = db.scalar(
            select(func.min(TherapySession.created_at)).where(
                TherapySession.patient_id == patient.id
            )
        )
        start = date_from or (first.astimezone(dt.UTC).date() if first is not None else today)
        end = date_to or today
        if end < start:
            raise InvalidInputError("the range's last day is before its first day")
        if (end - start).days > MAX_RANGE_DAYS:
            raise InvalidInputError(f"the range may span at most {MAX_RANGE_DAYS} days")
        r = ReportInput(
            patient=patient,
            date_from=start,
            date_to=end,
            with_notes=may_read_notes(p, patient.therapist_id),
            requested_by=p.username,
            generated_at=utcnow(),
            reach_m=ctx.settings.l1_m + ctx.settings.l2_m,
        )
        return report_html(ctx.db, db, r), patient.code, start, end


@router.get(
    "/patients/{patient_id}/report.pdf",
    response_class=Response,
    responses={
        200: {
            "content": {"application/pdf": {"schema": {"type": "string", "format": "binary"}}},
            "description": "the progress report (A4 PDF)",
        },
        **errors(401, 403, 404, 422),
    },
    summary="The patient's printable progress report over a date range (PDF)",
)
async def patient_report(
    patient_id: uuid.UUID,
    p: Clinical,
    ctx: CtxDep,
    date_from: Annotated[dt.date | None, Query(description="first day (UTC)")] = None,
    date_to: Annotated[dt.date | None, Query(description="last day (UTC); null: today")] = None,
) -> Response:
    """Prescriptions over time, dose (per kind, week and session), measures with their
    trends and charts, the therapist's session notes (not for researchers) and the
    workspace limits, for the sessions whose start falls in the range (inclusive)."""
    document, code, start, end = await run_in_threadpool(
        _document, ctx, p, patient_id, date_from, date_to
    )
    pdf = await run_in_threadpool(render_pdf, document)
    await run_in_threadpool(
        audit.record_now,
        ctx.db,
        p,
        action="report.export",
        patient_id=patient_id,
        target=f"report {start.isoformat()}..{end.isoformat()}",
    )
    return Response(
        content=pdf,
        media_type="application/pdf",
        headers={
            "Content-Disposition": (
                f'attachment; filename="report-{code}-{start.isoformat()}-{end.isoformat()}.pdf"'
            )
        },
    )
