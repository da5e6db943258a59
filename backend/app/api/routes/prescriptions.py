"""Prescriptions: versioned per patient, stored with the mapper's result (layer: backend app).

An infeasible prescription may be saved as a draft; activating it is a 409 with the violations.
The mapping (:func:`backend.app.services.mapping.map_for_patient`) uses the patient's caps
(which only tighten the clinic's) and checks the reference pose against the patient's workspace.
"""

from __future__ import annotations

import uuid

from fastapi import APIRouter, status
from sqlalchemy import func, select

from backend.app import audit
from backend.app.access import patient_for, prescription_for
from backend.app.api.convert import prescription_public
from backend.app.db.models import Prescription, PrescriptionStatus
from backend.app.deps import Clinical, CtxDep, ReadDb, TherapistWrite, short_read
from backend.app.schemas.clinical import PrescriptionCreate, PrescriptionPublic
from backend.app.schemas.common import errors
from backend.app.schemas.stiffness import MapResponse, ViolationOut
from backend.app.services.errors import InfeasiblePrescriptionError
from backend.app.services.mapping import map_for_patient
from backend.app.services.prescriptions import retire_active
from backend.app.services.workspace import latest_region

router = APIRouter(tags=["prescriptions"])


def _infeasible(result: MapResponse) -> InfeasiblePrescriptionError:
    return InfeasiblePrescriptionError(
        "an infeasible prescription cannot be activated (save it as a draft)", result.violations
    )


@router.post(
    "/patients/{patient_id}/prescriptions",
    response_model=PrescriptionPublic,
    status_code=status.HTTP_201_CREATED,
    responses=errors(401, 403, 404, 409, 422),
    summary="Save a new prescription version (draft, or active when feasible)",
)
def create_prescription(
    patient_id: uuid.UUID, body: PrescriptionCreate, p: TherapistWrite, ctx: CtxDep
) -> PrescriptionPublic:
    with ctx.db.writer() as s:
        patient = patient_for(ctx, s, p, patient_id, write=True)
        result = map_for_patient(ctx.settings, patient, body, latest_region(s, patient.id))
        if body.activate and not result.feasible:
            raise _infeasible(result)
        version = (
            s.scalar(
                select(func.coalesce(func.max(Prescription.version), 0)).where(
                    Prescription.patient_id == patient.id
                )
            )
            or 0
        ) + 1
        if body.activate:
            retire_active(s, patient.id)
        row = Prescription(
            patient_id=patient.id,
            version=version,
            status=PrescriptionStatus.ACTIVE if body.activate else PrescriptionStatus.DRAFT,
            request=body.model_dump(mode="json", exclude={"activate"}),
            result=result.model_dump(mode="json"),
            feasible=result.feasible,
            created_by=p.user_id,
        )
        s.add(row)
        s.flush()
        audit.record_by(
            s,
            p,
            action="prescription.create",
            patient_id=patient.id,
            target=f"prescription {row.id}",
            to_value={
                "version": version,
                "status": str(row.status),
                "feasible": row.feasible,
                "request": row.request,
            },
        )
        return prescription_public(row)


@router.get(
    "/patients/{patient_id}/prescriptions",
    response_model=list[PrescriptionPublic],
    responses=errors(401, 403, 404, 422),
    summary="A patient's prescription versions",
)
@short_read
def list_prescriptions(
    patient_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> list[PrescriptionPublic]:
    patient = patient_for(ctx, db, p, patient_id)
    rows = db.scalars(
        select(Prescription)
        .where(Prescription.patient_id == patient.id)
        .order_by(Prescription.version)
    )
    return [prescription_public(r) for r in rows]


@router.get(
    "/prescriptions/{prescription_id}",
    response_model=PrescriptionPublic,
    responses=errors(401, 403, 404, 422),
    summary="Read a prescription version",
)
@short_read
def read_prescription(
    prescription_id: uuid.UUID, p: Clinical, ctx: CtxDep, db: ReadDb
) -> PrescriptionPublic:
    return prescription_public(prescription_for(ctx, db, p, prescription_id))


@router.post(
    "/prescriptions/{prescription_id}/activate",
    response_model=PrescriptionPublic,
    responses=errors(401, 403, 404, 409, 422),
    summary="Activate a feasible prescription version (the previous active one is retired)",
)
def activate_prescription(
    prescription_id: uuid.UUID, p: TherapistWrite, ctx: CtxDep
) -> PrescriptionPublic:
    with ctx.db.writer() as s:
        row = prescription_for(ctx, s, p, prescription_id, write=True)
        if not row.feasible:
            raise _infeasible(MapResponse.model_validate(row.result))
        if row.status is PrescriptionStatus.ACTIVE:
            return prescription_public(row)
        # The patient's workspace may have been recorded (again) since this version was saved.
        region = latest_region(s, row.patient_id)
        p0 = row.result.get("p0_m")
        why = (
            None
            if region is None or p0 is None
            else region.refusal("the hand's reference point", (float(p0[0]), float(p0[1])))
        )
        if why is not None:
            raise InfeasiblePrescriptionError(
                "this version cannot be activated: the patient's workspace was recorded after "
                "it was saved",
                [
                    ViolationOut(
                        limit="patient_region",
                        joint=None,
                        value=0.0,
                        bound=0.0,
                        unit="m",
                        message=why,
                    )
                ],
            )
        before = str(row.status)
        retire_active(s, row.patient_id)
        row.status = PrescriptionStatus.ACTIVE
        audit.record_by(
            s,
            p,
            action="prescription.activate",
            patient_id=row.patient_id,
            target=f"prescription {row.id}",
            from_value={"status": before, "version": row.version},
            to_value={"status": str(row.status), "version": row.version},
        )
        return prescription_public(row)
