"""``POST /api/stiffness/map``, ``POST /api/stiffness/maps`` and ``POST /api/stiffness/pose``
(layer: backend app).

Pure computation on no patient data: no authentication; bounded per client by
:mod:`backend.app.throttle`. Bad input is a 422 with a message.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, HTTPException, status
from fastapi.concurrency import run_in_threadpool

from backend.app.api.convert import mapping_public, nullable
from backend.app.deps import SettingsDep
from backend.app.schemas.stiffness import (
    MapRequest,
    MapResponse,
    MapsRequest,
    MapsResponse,
    PoseRequest,
    PoseResponse,
)
from backend.app.services.mapping import map_request
from backend.app.throttle import public_call, public_map_slot
from backend.stiffness import grid_over_limits, workspace_map
from hardware.arm import forward_kinematics, inverse_kinematics_masked, singularity_margin_rad

router = APIRouter(prefix="/stiffness", tags=["stiffness"])

_ERRORS: dict[int | str, dict[str, Any]] = {
    422: {"description": "Invalid input: the message says what is wrong."},
    429: {"description": "Too many requests from this address (Retry-After)."},
}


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
    # In the thread pool, not on the event loop: with the command path's accuracy (48
    # directions at three amplitudes) and the envelope check, one mapping is ~5 ms of Python
    # on the 2-vCPU host (it was ~1 ms and ran inline); in a thread the GIL's switch interval
    # lets the e-stop and the live stream run between its slices.
    caps = settings.clinic_caps()
    return await run_in_threadpool(lambda: mapping_public(map_request(settings, body, caps)))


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
        ratio_theta1_m2_per_rad=nullable(m.ratio_per_m2[..., 0]),
        ratio_theta2_m2_per_rad=nullable(m.ratio_per_m2[..., 1]),
        worst_error=nullable(m.worst_error),
        singular=m.singular.tolist(),
        unreachable=m.unreachable.tolist(),
        infeasible=m.infeasible.tolist(),
        ideal_worst_error=nullable(m.worst_error_ideal),
    )


@router.post(
    "/pose",
    response_model=PoseResponse,
    responses=_ERRORS,
    summary="The arm's pose for a hand position on the table (or the hand for joint angles)",
    dependencies=[Depends(public_call)],
)
def pose(body: PoseRequest, settings: SettingsDep) -> PoseResponse:
    """The joint angles that put the hand at ``hand_m`` on the arm's working elbow branch, or
    the hand's position for ``q_rad``. 422 when the hand position is out of the arm's reach
    (the message gives the reach in cm)."""
    g = settings.geometry()
    r_min_m, r_max_m = abs(g.l1_m - g.l2_m), g.l1_m + g.l2_m
    if body.hand_m is not None:
        p = np.asarray(body.hand_m, dtype=np.float64)
        q, ok = inverse_kinematics_masked(g, p, branch=1)
        if not bool(ok):
            r_cm = 100.0 * float(np.hypot(p[0], p[1]))
            raise HTTPException(
                status.HTTP_422_UNPROCESSABLE_CONTENT,
                detail=f"the hand at ({100 * p[0]:.1f}, {100 * p[1]:.1f}) cm is {r_cm:.1f} cm "
                f"from the shoulder; the arm reaches from {100 * r_min_m:.1f} to "
                f"{100 * r_max_m:.1f} cm",
            )
    else:
        q = np.asarray(body.q_rad, dtype=np.float64)
        p = forward_kinematics(g, q)
    within = bool(np.all(q >= np.asarray(g.q_min_rad)) and np.all(q <= np.asarray(g.q_max_rad)))
    return PoseResponse(
        hand_m=[float(p[0]), float(p[1])],
        q_rad=[float(q[0]), float(q[1])],
        singularity_margin_rad=float(singularity_margin_rad(q)),
        within_joint_limits=within,
        reach_m=[r_min_m, r_max_m],
        link_lengths_m=[g.l1_m, g.l2_m],
    )
