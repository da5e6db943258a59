"""A stiffness request mapped under the clinic's or a patient's caps (layer: backend app, below
the routes).

``POST /api/stiffness/map`` maps under the clinic's caps; a prescription (saved, or changed
during a session from the REST API or the 3D view) is mapped with :func:`map_for_patient`:
under the patient's caps, which only tighten the clinic's, and with its reference pose checked
against the patient's workspace.
"""

from __future__ import annotations

import math

import numpy as np

from backend.app.api.convert import mapping_public
from backend.app.db.models import Patient
from backend.app.schemas.stiffness import MapRequest, MapResponse, ViolationOut
from backend.app.services.errors import InvalidInputError
from backend.app.settings import Settings
from backend.app.workspace import Region
from backend.stiffness import (
    ClinicCaps,
    CommandGrid,
    MappingResult,
    map_stiffness,
    stiffness_from_ellipse,
    stiffness_matrix,
)

__all__ = ["map_for_patient", "map_request", "patient_caps"]


def map_request(settings: Settings, body: MapRequest, caps: ClinicCaps) -> MappingResult:
    """Map a request under ``caps`` (the clinic's, or a patient's tighter ones).

    Raises:
        InvalidInputError: with the mapper's message, for input it cannot map.
    """
    try:
        if body.ellipse is not None:
            k = stiffness_from_ellipse(
                body.ellipse.k_major_n_per_m, body.ellipse.k_minor_n_per_m, body.ellipse.angle_rad
            )
        else:
            if body.kx_n_per_m is None or body.ky_n_per_m is None:  # MapRequest refuses this
                raise RuntimeError("a map request without an ellipse needs kx and ky")
            k = stiffness_matrix(body.kx_n_per_m, body.ky_n_per_m, body.kxy_n_per_m)
        return map_stiffness(
            settings.geometry(),
            np.array(body.q_rad),
            k,
            np.array(body.displacement_m),
            body.method,
            kd_nms_per_rad=None if body.kd_nms_per_rad is None else np.array(body.kd_nms_per_rad),
            motors=settings.motor_limits(),
            caps=caps,
            envelope_m=body.envelope_m,
            envelope_shape=body.envelope_shape,
            grid=CommandGrid(rate_hz=settings.control_rate_hz),
        )
    except ValueError as exc:
        raise InvalidInputError(str(exc)) from exc


def patient_caps(settings: Settings, patient: Patient) -> ClinicCaps:
    """The clinic's caps tightened by the patient's (a patient's None keeps the clinic's)."""
    clinic = settings.clinic_caps()
    return ClinicCaps(
        k_max_n_per_m=min(clinic.k_max_n_per_m, patient.k_max_n_per_m or clinic.k_max_n_per_m),
        force_max_n=min(clinic.force_max_n, patient.force_max_n or clinic.force_max_n),
        min_singularity_margin_rad=clinic.min_singularity_margin_rad,
    )


def map_for_patient(
    settings: Settings, patient: Patient, body: MapRequest, region: Region | None = None
) -> MapResponse:
    """The mapper's result under the patient's caps, plus the patient's workspace check (a
    reference pose outside their joint ranges, or a reference point outside their recorded
    workspace ``region``, makes the result infeasible, with a violation each).

    Raises:
        InvalidInputError: input the mapper cannot map.
    """
    out = mapping_public(map_request(settings, body, patient_caps(settings, patient)))
    extra: list[ViolationOut] = []
    for i in (0, 1):
        q = body.q_rad[i]
        if patient.q_min_rad is not None and q < patient.q_min_rad[i]:
            extra.append(_outside_workspace(i, q, patient.q_min_rad[i], "below"))
        if patient.q_max_rad is not None and q > patient.q_max_rad[i]:
            extra.append(_outside_workspace(i, q, patient.q_max_rad[i], "above"))
    if region is not None:
        p0 = (float(out.p0_m[0]), float(out.p0_m[1]))
        why = region.refusal("the hand's reference point", p0)
        if why is not None:
            extra.append(
                ViolationOut(
                    limit="patient_region",
                    joint=None,
                    value=region.outside_by_m(p0),
                    bound=0.0,
                    unit="m",
                    message=why,
                )
            )
    if extra:
        out = out.model_copy(update={"feasible": False, "violations": [*out.violations, *extra]})
    return out


def _outside_workspace(i: int, q: float, bound: float, side: str) -> ViolationOut:
    return ViolationOut(
        limit="patient_workspace",
        joint=i,
        value=q,
        bound=bound,
        unit="rad",
        message=f"joint {i + 1} of the reference pose at {math.degrees(q):.1f}° is {side} "
        f"the patient's range of motion ({'from' if side == 'below' else 'up to'} "
        f"{math.degrees(bound):.1f}°)",
    )
