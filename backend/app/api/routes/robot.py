"""``/api/robot``: status and the robot-wide software e-stop (layer: backend app)."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.concurrency import run_in_threadpool

from backend.app.access import StopCaller
from backend.app.db.models import Patient, Role, TherapySession
from backend.app.deps import AnyUser, CtxDep, ReadDb, short_read
from backend.app.schemas.clinical import EStopGate, RobotStatus
from backend.app.schemas.common import errors
from backend.gate import gate_key, issue_capability

router = APIRouter(prefix="/robot", tags=["robot"])


def _status(ctx: CtxDep, db: ReadDb, p: AnyUser) -> RobotStatus:
    ctl = ctx.sessions.control()
    mine = None
    if ctl is not None:
        row = db.get(TherapySession, ctl.session_id)
        patient = None if row is None else db.get(Patient, row.patient_id)
        if patient is not None and (p.role is Role.RESEARCHER or patient.therapist_id == p.user_id):
            mine = ctl.session_id
    return RobotStatus(
        available=ctx.robot.available,
        simulated=ctx.robot.simulated,
        active_session_id=mine,
        robot_in_use=ctl is not None,
        link_lengths_m=[ctx.settings.l1_m, ctx.settings.l2_m],
        estop_gate=_gate(ctx, p),
    )


def _gate(ctx: CtxDep, p: AnyUser) -> EStopGate | None:
    """The e-stop gate for this user: anyone logged in may stop the arm (as through the
    robot-wide e-stop route), so anyone logged in gets a capability."""
    if ctx.gate is None or not ctx.gate.alive:
        return None
    return EStopGate(
        url=ctx.settings.gate_url,
        port=ctx.settings.resolved_gate_port(),
        capability=issue_capability(
            gate_key(ctx.secret_key), user_id=p.user_id, username=p.username
        ),
    )


@router.get("", response_model=RobotStatus, responses=errors(401), summary="Robot status")
@short_read
def robot_status(p: AnyUser, ctx: CtxDep, db: ReadDb) -> RobotStatus:
    return _status(ctx, db, p)


@router.post(
    "/estop",
    response_model=RobotStatus,
    responses=errors(401, 503),
    summary="Software e-stop of the robot (any authenticated user)",
)
async def robot_estop(p: StopCaller, ctx: CtxDep, db: ReadDb) -> RobotStatus:
    """The control process goes to the safe state within one cycle and latches the e-stop
    until a therapist recovers; the session holding the robot is aborted. The hardware e-stop
    (a power cut) is independent of all software.

    The e-stop is sent on the event loop as soon as the caller is authenticated, before any
    database work or thread-pool wait; aborting the session and the answer follow."""
    t_sent = ctx.sessions.estop_now(actor=p.username)

    def rest() -> RobotStatus:
        ctx.sessions.estop(None, actor=p.username, user_id=p.user_id, sent_at_s=t_sent)
        return _status(ctx, db, p)

    return await run_in_threadpool(rest)
