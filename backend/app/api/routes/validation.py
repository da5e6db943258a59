"""``/api/validation/runs``: the stiffness validation experiment on the simulated rig.

Layer: backend app. Any logged-in user may run it (researchers too: it is a simulation and
never touches the robot). The real rig runs from the robot's command line
(``python -m backend.validation``), because it needs the CAN bus for itself.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, HTTPException, status
from fastapi.responses import FileResponse
from pydantic import BaseModel, ConfigDict, Field

from backend.app import audit
from backend.app.access import not_found
from backend.app.context import AppContext
from backend.app.db.models import Role
from backend.app.deps import AnyUser, CtxDep, Principal, Scope, require
from backend.app.schemas.common import errors
from backend.app.validation_runs import RunState
from backend.stiffness import Axis, Method

router = APIRouter(prefix="/validation", tags=["validation"])
AnyWriter = Annotated[Principal, Depends(require(*Role, scope=Scope.WRITE))]

StrictPos = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
Angle = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-math.pi, le=math.pi)]


class RunCreate(BaseModel):
    """A protocol to run; every field defaults to the paper's Table I (24 tests)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"preset": "ideal", "method": "paper", "stiffnesses_n_per_m": [1000, 2000]}
            ]
        },
    )

    preset: Literal["ideal", "nonideal"] = Field(
        default="ideal",
        description="ideal: rigid, no friction; nonideal: backlash, compliance, friction, noise",
    )
    method: Method = Method.PAPER
    poses_rad: (
        Annotated[
            list[Annotated[list[Angle], Field(min_length=2, max_length=2)]],
            Field(min_length=1, max_length=6),
        ]
        | None
    ) = None
    axes: Annotated[list[Axis], Field(min_length=1, max_length=2)] | None = None
    stiffnesses_n_per_m: (
        Annotated[
            list[Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=5000)]],
            Field(min_length=1, max_length=12),
        ]
        | None
    ) = None
    step_m: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0.001, le=0.03)] | None = (
        None
    )
    cycles: Annotated[int, Field(strict=True, ge=1, le=5)] | None = None

    def protocol_json(self) -> dict[str, Any]:
        """The protocol (``backend.validation.ValidationProtocol``) as JSON data."""
        from backend.validation import TABLE_I, ValidationProtocol

        data = TABLE_I.to_json()
        data["method"] = self.method.value
        if self.poses_rad is not None:
            data["poses_rad"] = [list(q) for q in self.poses_rad]
        if self.axes is not None:
            data["axes"] = [a.value for a in self.axes]
        if self.stiffnesses_n_per_m is not None:
            data["stiffnesses_n_per_m"] = list(self.stiffnesses_n_per_m)
        if self.step_m is not None:
            data["step_m"] = self.step_m
        if self.cycles is not None:
            data["cycles"] = self.cycles
        data["name"] = "Table I" if data == TABLE_I.to_json() else "custom"
        return ValidationProtocol.from_json(data).to_json()  # validated


class RunPublic(BaseModel):
    id: str
    status: str = Field(
        description="queued, running, cancelling, complete, cancelled, incomplete, failed, "
        "interrupted (the service stopped: resume it)"
    )
    preset: str
    protocol: dict[str, Any]
    created_at: str
    created_by: str
    error: str | None
    progress: dict[str, Any] = Field(
        description="tests and stops done, rig (simulated) and wall time, eta_s (seconds left)"
    )


def _public(r: RunState) -> RunPublic:
    return RunPublic(**r.__dict__)


def _refuse_during_therapy(ctx: AppContext) -> None:
    """A run would compete with the control loop for the processor: none during a session."""
    if ctx.sessions.control() is not None:
        raise HTTPException(
            status.HTTP_409_CONFLICT,
            detail="a therapy session holds the robot: run the validation when it has ended",
        )


def _run(ctx: AppContext, run_id: str) -> RunState:
    r = ctx.validation.get(run_id)
    if r is None:
        raise not_found("validation run")
    return r


@router.post(
    "/runs",
    response_model=RunPublic,
    status_code=status.HTTP_202_ACCEPTED,
    responses=errors(401, 403, 409, 422),
    summary="Start a validation run on the simulated rig (Table I by default)",
)
def start_run(body: RunCreate, p: AnyWriter, ctx: CtxDep) -> RunPublic:
    """Runs in its own process; poll ``GET /runs/{id}`` for progress. Refused (409) while
    another run is running or a therapy session holds the robot (it would compete with the
    control loop for the processor)."""
    try:
        protocol = body.protocol_json()
    except ValueError as exc:
        raise HTTPException(status.HTTP_422_UNPROCESSABLE_CONTENT, detail=str(exc)) from exc
    _refuse_during_therapy(ctx)
    r = ctx.validation.start(preset=body.preset, protocol=protocol, user=p.username)
    audit.record_now(
        ctx.db,
        p,
        action="validation.start",
        target=f"validation run {r.id}",
        to_value={"preset": body.preset},
    )
    return _public(r)


@router.get(
    "/runs", response_model=list[RunPublic], responses=errors(401, 403), summary="List runs"
)
def list_runs(_p: AnyUser, ctx: CtxDep) -> list[RunPublic]:
    return [_public(r) for r in ctx.validation.list()]


@router.get(
    "/runs/{run_id}",
    response_model=RunPublic,
    responses=errors(401, 403, 404),
    summary="A run, with its progress",
)
def read_run(run_id: str, _p: AnyUser, ctx: CtxDep) -> RunPublic:
    return _public(_run(ctx, run_id))


@router.post(
    "/runs/{run_id}/cancel",
    response_model=RunPublic,
    status_code=status.HTTP_202_ACCEPTED,
    responses=errors(401, 403, 404, 409),
    summary="Cancel a running run (safe state; finished tests are kept)",
)
def cancel_run(run_id: str, p: AnyWriter, ctx: CtxDep) -> RunPublic:
    _run(ctx, run_id)
    return _public(ctx.validation.cancel(run_id))


@router.post(
    "/runs/{run_id}/resume",
    response_model=RunPublic,
    status_code=status.HTTP_202_ACCEPTED,
    responses=errors(401, 403, 404, 409),
    summary="Resume a cancelled, incomplete or interrupted run (finished tests are skipped)",
)
def resume_run(run_id: str, p: AnyWriter, ctx: CtxDep) -> RunPublic:
    _run(ctx, run_id)
    _refuse_during_therapy(ctx)
    return _public(ctx.validation.resume(run_id))


@router.get(
    "/runs/{run_id}/report",
    response_class=FileResponse,
    responses={200: {"content": {"text/html": {}}}, **errors(401, 403, 404, 409)},
    summary="The run's HTML report (figures embedded); written on first request",
)
def report(run_id: str, _p: AnyUser, ctx: CtxDep) -> FileResponse:
    from backend.validation import write_report

    r = _run(ctx, run_id)
    if r.status in ("queued", "running", "cancelling"):
        raise HTTPException(status.HTTP_409_CONFLICT, detail=f"the run is {r.status}")
    run_dir = ctx.validation.run_dir(run_id)
    index = run_dir / "report" / "index.html"
    if not index.is_file():
        try:
            index = write_report(run_dir)
        except (ValueError, FileNotFoundError) as exc:
            raise HTTPException(
                status.HTTP_409_CONFLICT, detail=f"no report for this run: {exc}"
            ) from exc
    return FileResponse(
        index,
        media_type="text/html",
        headers={"Content-Disposition": f'inline; filename="validation-{run_id}.html"'},
    )
