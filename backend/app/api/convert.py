"""ORM rows and mapper results → public schemas (layer: backend app edge)."""

from __future__ import annotations

import uuid
from typing import Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy.orm import Session, object_session

from backend.app.context import AppContext
from backend.app.db.models import (
    ApiToken,
    ExerciseRun,
    Patient,
    Prescription,
    Role,
    SessionNote,
    TherapySession,
    User,
)
from backend.app.exercise_runs import status_json
from backend.app.principals import Principal
from backend.app.schemas.accounts import ApiTokenPublic
from backend.app.schemas.clinic import SessionNoteOut
from backend.app.schemas.clinical import (
    PatientCaps,
    PatientPublic,
    PrescriptionPublic,
    SessionPublic,
)
from backend.app.schemas.exercises import ExerciseGeometryOut, ExerciseOut, ExerciseStatusOut
from backend.app.schemas.stiffness import (
    AmplitudeAccuracyOut,
    EllipseOut,
    Ellipses,
    EnvelopeOut,
    ForceProfileOut,
    MapResponse,
    ViolationOut,
    finite_or_none,
)
from backend.app.sessions import recording_stats
from backend.stiffness import Ellipse, MappingResult, ellipse_of


def patient_public(row: Patient, p: Principal) -> PatientPublic:
    """A patient as ``p`` may see it (researchers: no notes)."""
    return PatientPublic(
        id=row.id,
        code=row.code,
        affected_side=row.affected_side,
        notes=None if p.role is Role.RESEARCHER else row.notes,
        caps=PatientCaps(
            k_max_n_per_m=row.k_max_n_per_m,
            force_max_n=row.force_max_n,
            q_min_rad=row.q_min_rad,
            q_max_rad=row.q_max_rad,
        ),
        retention_hold=row.retention_hold,
        created_at=row.created_at,
        updated_at=row.updated_at,
    )


def prescription_public(row: Prescription) -> PrescriptionPublic:
    """The public form of a prescription version, with the user name of who saved it."""
    db = object_session(row)
    author = db.get(User, row.created_by) if db is not None else None
    return PrescriptionPublic(
        created_by=None if author is None else author.username,
        id=row.id,
        patient_id=row.patient_id,
        version=row.version,
        status=row.status,
        feasible=row.feasible,
        request=row.request,
        result=MapResponse.model_validate(row.result),
        created_at=row.created_at,
    )


def session_public(ctx: AppContext, db: Session, row: TherapySession) -> SessionPublic:
    ctl = ctx.sessions.control()
    holds = ctl is not None and ctl.session_id == row.id
    chunks, samples = recording_stats(db, row.id)
    return SessionPublic(
        id=row.id,
        patient_id=row.patient_id,
        prescription_id=row.prescription_id,
        state=row.state,
        interrupted=row.interrupted,
        abort_reason=row.abort_reason,
        holds_robot=holds,
        lease_remaining_s=ctl.lease_remaining_s if holds and ctl else None,
        recording_chunks=chunks,
        recording_samples=samples,
        has_recording=samples > 0,
        stop_reason=row.stop_reason,
        stops=row.stops or 0,
        needs_calibration=bool(row.needs_calibration),
        end_reason=row.end_reason,
        created_at=row.created_at,
        started_at=row.started_at,
        ended_at=row.ended_at,
    )


def exercise_public(ctx: AppContext, db: Session, run: ExerciseRun) -> ExerciseOut:
    """An exercise run, with the control process's live status while it is the open one."""
    author = db.get(User, run.started_by)
    live_id, status = ctx.sessions.exercise_live(run.session_id)
    return ExerciseOut(
        id=run.id,
        session_id=run.session_id,
        spec=run.spec,
        geometry=ExerciseGeometryOut.model_validate(run.geometry),
        virtual_patient=run.virtual_patient,
        started_by=None if author is None else author.username,
        started_at=run.started_at,
        ended_at=run.ended_at,
        end_reason=run.end_reason,
        mean_k_scale=run.mean_k_scale,
        trials_ended=run.trials_ended,
        trials_succeeded=run.trials_succeeded,
        status=(
            ExerciseStatusOut.model_validate(status_json(status))
            if live_id == run.id and run.ended_at is None and status is not None
            else None
        ),
    )


def nullable(a: NDArray[np.float64]) -> Any:
    """Nested lists with NaN/inf replaced by None."""
    out = a.astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def _ellipse(e: Ellipse) -> EllipseOut:
    return EllipseOut(
        k_major_n_per_m=e.k_major_n_per_m, k_minor_n_per_m=e.k_minor_n_per_m, angle_rad=e.angle_rad
    )


def mapping_public(r: MappingResult) -> MapResponse:
    """A mapping result as the API (and a stored prescription) gives it."""
    p = r.profile
    return MapResponse(
        method=r.method,
        p0_m=r.p0_m.tolist(),
        k_theta_nm_per_rad=nullable(r.k_theta_nm_per_rad),
        kd_nms_per_rad=r.kd_nms_per_rad.tolist(),
        delta_q_rad=r.joint.delta_q_rad.tolist(),
        joint_motion_share=nullable(r.joint.joint_motion_share),
        kq_nm_per_rad=r.joint.kq_nm_per_rad.tolist(),
        target_k_n_per_m=r.k_target_n_per_m.tolist(),
        achieved_k_n_per_m=nullable(r.k_achieved_n_per_m),
        gains_only_k_n_per_m=nullable(r.k_gains_only_n_per_m),
        ellipse=Ellipses(
            requested=_ellipse(r.requested_ellipse),
            achieved=None if r.achieved_ellipse is None else _ellipse(r.achieved_ellipse),
        ),
        worst_error=finite_or_none(r.worst_error),
        reachability_residual=r.reachability_residual,
        force_profile=ForceProfileOut(
            direction=p.direction.tolist(),
            s_m=p.s_m.tolist(),
            force_n=p.force_n.tolist(),
            force_along_n=p.force_along_n.tolist(),
            k_plus_n_per_m=p.k_plus_n_per_m,
            k_minus_n_per_m=p.k_minus_n_per_m,
            k_designated_n_per_m=p.k_designated_n_per_m,
            asymmetry=p.asymmetry,
        ),
        ideal_k_n_per_m=nullable(r.k_ideal_n_per_m),
        ideal_worst_error=finite_or_none(r.worst_error_ideal),
        by_amplitude=[]
        if r.accuracy is None
        else [
            AmplitudeAccuracyOut(
                amplitude_m=a.amplitude_m,
                achieved_k_n_per_m=nullable(a.k_achieved_n_per_m),
                achieved=_ellipse(ellipse_of(a.k_achieved_n_per_m))
                if bool(np.all(np.isfinite(a.k_achieved_n_per_m)))
                else None,
                worst_error=finite_or_none(a.worst_error),
                quantisation_floor=finite_or_none(a.floor),
                worst_direction=a.worst_direction.tolist(),
            )
            for a in r.accuracy.amplitudes
        ],
        host_delay_s=None if r.accuracy is None else r.accuracy.host_delay_s,
        envelope=None
        if r.envelope is None
        else EnvelopeOut(
            envelope_m=r.envelope.envelope_m,
            shape=r.envelope.shape.value,
            tau_command_nm=r.envelope.tau_command_nm.tolist(),
            tau_ff_nm=r.envelope.tau_ff_nm.tolist(),
            tau_measured_nm=r.envelope.tau_measured_nm.tolist(),
            force_n=float(r.envelope.force_n),
            singularity_margin_rad=float(r.envelope.singularity_margin_rad),
            reachable=bool(r.envelope.reachable),
        ),
        feasible=r.feasible,
        violations=[
            ViolationOut(
                limit=v.limit.value,
                joint=v.joint,
                value=v.value,
                bound=v.bound,
                unit=v.unit,
                message=v.message,
            )
            for v in r.violations
        ],
    )


def token_public(t: ApiToken) -> ApiTokenPublic:
    """An API token as the API shows it (never its secret)."""
    return ApiTokenPublic(
        id=t.id,
        name=t.name,
        scopes=t.scopes.split(","),
        created_at=t.created_at,
        expires_at=t.expires_at,
        revoked=t.revoked,
    )


def note_public(db: Session, session_id: uuid.UUID, note: SessionNote | None) -> SessionNoteOut:
    """A session's note as the API shows it (empty when there is none)."""
    if note is None:
        return SessionNoteOut(session_id=session_id, text="", updated_at=None, updated_by=None)
    author = db.get(User, note.updated_by)
    return SessionNoteOut(
        session_id=session_id,
        text=note.text,
        updated_at=note.updated_at,
        updated_by=None if author is None else author.username,
    )
