"""``POST /api/stiffness/map`` and ``POST /api/stiffness/maps`` (layer: backend app).

Pure computation on no patient data: no authentication; bounded per client by
:mod:`backend.app.throttle`. Bad input is a 422 with a message.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, status
from numpy.typing import NDArray

from backend.app.deps import SettingsDep
from backend.app.inline import run_inline
from backend.app.schemas.stiffness import (
    EllipseOut,
    Ellipses,
    ForceProfileOut,
    MapRequest,
    MapResponse,
    MapsRequest,
    MapsResponse,
    ViolationOut,
    finite_or_none,
)
from backend.app.settings import Settings
from backend.app.throttle import public_call, public_map_slot
from backend.stiffness import (
    ClinicCaps,
    Ellipse,
    MappingResult,
    grid_over_limits,
    map_stiffness,
    stiffness_from_ellipse,
    stiffness_matrix,
    workspace_map,
)

router = APIRouter(prefix="/stiffness", tags=["stiffness"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    422: {"description": "Invalid input: the message says what is wrong."},
    429: {"description": "Too many requests from this address (Retry-After)."},
}


def _nullable(a: NDArray[np.float64]) -> Any:
    """Nested lists with NaN/inf replaced by None."""
    out = a.astype(object)
    out[~np.isfinite(a)] = None
    return out.tolist()


def _ellipse(e: Ellipse) -> EllipseOut:
    return EllipseOut(
        k_major_n_per_m=e.k_major_n_per_m, k_minor_n_per_m=e.k_minor_n_per_m, angle_rad=e.angle_rad
    )


def to_response(r: MappingResult) -> MapResponse:
    """Serialise a mapping result."""
    p = r.profile
    return MapResponse(
        method=r.method,
        p0_m=r.p0_m.tolist(),
        k_theta_nm_per_rad=_nullable(r.k_theta_nm_per_rad),
        kd_nms_per_rad=r.kd_nms_per_rad.tolist(),
        delta_q_rad=r.joint.delta_q_rad.tolist(),
        joint_motion_share=_nullable(r.joint.joint_motion_share),
        kq_nm_per_rad=r.joint.kq_nm_per_rad.tolist(),
        target_k_n_per_m=r.k_target_n_per_m.tolist(),
        achieved_k_n_per_m=_nullable(r.k_achieved_n_per_m),
        gains_only_k_n_per_m=_nullable(r.k_gains_only_n_per_m),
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


@router.post(
    "/map",
    response_model=MapResponse,
    responses=_ERRORS,
    summary="Map an endpoint stiffness to joint stiffnesses",
    dependencies=[Depends(public_call)],
)
async def map_one(body: MapRequest, settings: SettingsDep) -> MapResponse:
    """Joint stiffnesses for the chosen method, the stiffness the endpoint really gets, the
    force along the predicted path (+ and - side), and feasibility with every violated limit."""
    # On the event loop (run_inline: one piece of work per loop iteration): one closed-form
    # mapping of fixed size (~1 ms of numpy on the 2-vCPU target) and no I/O. A thread would
    # not run it alongside the loop (the GIL) and the hop to the pool and back cost more than
    # the mapping (benchmarks/service.py). The workspace maps below are bounded by
    # max_map_points but large: they stay in the pool.
    caps = settings.clinic_caps()
    return await run_inline(lambda: to_response(map_request(settings, body, caps)))


def map_request(settings: Settings, body: MapRequest, caps: ClinicCaps) -> MappingResult:
    """Map a request under ``caps`` (the clinic's, or a patient's tighter ones).

    Raises:
        HTTPException: 422 with the mapper's message for input it cannot map.
    """
    try:
        if body.ellipse is not None:
            k = stiffness_from_ellipse(
                body.ellipse.k_major_n_per_m, body.ellipse.k_minor_n_per_m, body.ellipse.angle_rad
            )
        else:
            assert body.kx_n_per_m is not None and body.ky_n_per_m is not None  # validated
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
        )
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=str(exc)) from exc


@router.post(
    "/maps",
    response_model=MapsResponse,
    responses={**_ERRORS, 503: {"description": "Busy with other maps (Retry-After)."}},
    summary="Workspace maps of joint stiffness / Cartesian stiffness (the paper's Figs. 2-5)",
    dependencies=[Depends(public_map_slot)],
)
def maps(body: MapsRequest, settings: SettingsDep) -> MapsResponse:
    """The ratio k_theta_i / k_axis over a grid covering the joint limits, with the singular
    band, the unreachable region and the infeasible region marked."""
    geometry = settings.geometry()
    try:
        t1, t2 = grid_over_limits(geometry, body.step_rad)
        if t1.size * t2.size > settings.max_map_points:
            raise ValueError(
                f"a step of {math.degrees(body.step_rad):.3f} deg gives {t1.size * t2.size} grid "
                f"points, more than the {settings.max_map_points} this API computes at once; "
                "use a larger step_rad or the command-line tool"
            )
        m = workspace_map(
            geometry,
            body.method,
            kx_n_per_m=body.kx_n_per_m,
            ky_n_per_m=body.ky_n_per_m,
            kxy_n_per_m=body.kxy_n_per_m,
            axis=body.axis,
            displacement_m=body.displacement_m,
            theta1_rad=t1,
            theta2_rad=t2,
            motors=settings.motor_limits(),
            caps=settings.clinic_caps(),
        )
    except (ValueError, OverflowError) as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=str(exc)) from exc
    return MapsResponse(
        method=m.method,
        axis=m.axis,
        theta1_rad=m.theta1_rad.tolist(),
        theta2_rad=m.theta2_rad.tolist(),
        ratio_theta1_m2_per_rad=_nullable(m.ratio_per_m2[..., 0]),
        ratio_theta2_m2_per_rad=_nullable(m.ratio_per_m2[..., 1]),
        worst_error=_nullable(m.worst_error),
        singular=m.singular.tolist(),
        unreachable=m.unreachable.tolist(),
        infeasible=m.infeasible.tolist(),
    )
