"""Changing a session's prescription (layer: backend app).

A new, feasible prescription version becomes the patient's active one and the session's. A
session that holds the robot may only be changed by the client holding its lease; while it is
running, the control process gets the new prescription first (it ramps to it) and the version
is written only once it acknowledged it. While armed (HOLD) or paused the arm keeps holding:
the next ``start`` / ``resume`` renders the new version (no motion without the therapist's
explicit action).
"""

from __future__ import annotations

import logging
import time
import uuid
from typing import TYPE_CHECKING, Any

from sqlalchemy import func, select

from backend.app import audit
from backend.app.db import Database
from backend.app.db.models import (
    Prescription,
    PrescriptionStatus,
    SessionEvent,
    SessionState,
    TherapySession,
)
from backend.app.robot import EventKind, RobotPrescription
from backend.app.sessions.errors import SessionConflictError
from backend.app.sessions.state import ACTIVE, Holding

if TYPE_CHECKING:
    from backend.app.sessions.bridge import ControlBridge
    from backend.app.sessions.machine import SessionMachine

__all__ = ["PrescriptionChange", "pair", "robot_prescription"]

_log = logging.getLogger(__name__)

S = SessionState


def robot_prescription(rx: Prescription) -> RobotPrescription:
    """What the control process renders for a stored prescription."""
    req, res = rx.request, rx.result
    k = res["target_k_n_per_m"]
    return RobotPrescription(
        q0_rad=pair(req["q_rad"]),
        k_n_per_m=(pair(k[0]), pair(k[1])),
        method=str(req["method"]),
        kp_nm_per_rad=pair(res["k_theta_nm_per_rad"]),
        kd_nms_per_rad=pair(res["kd_nms_per_rad"]),
        d_m=pair(req["displacement_m"]),
    )


def pair(v: Any) -> tuple[float, float]:
    """Two floats of a stored JSON pair."""
    a, b = v
    return (float(a), float(b))


class PrescriptionChange:
    """:meth:`change` (see the module docstring)."""

    def __init__(self, db: Database, machine: SessionMachine, bridge: ControlBridge) -> None:
        self._db = db
        self._machine = machine
        self._bridge = bridge

    def change(
        self,
        session_id: uuid.UUID,
        *,
        holder: str,
        user_id: uuid.UUID,
        actor: str,
        request: dict[str, Any],
        result: dict[str, Any],
    ) -> Prescription:
        """See :meth:`backend.app.sessions.SessionManager.change_prescription`."""
        m = self._machine
        with m.lock:
            state, patient_id = m.state_of(session_id)
            if state in (S.ENDED, S.ABORTED):
                raise SessionConflictError(f"the session is {state}: its prescription is final")
            c = m.holder_control(session_id, holder) if state in ACTIVE else None
            new = Prescription(
                patient_id=patient_id,
                status=PrescriptionStatus.ACTIVE,
                request=request,
                result=result,
                feasible=True,
                created_by=user_id,
            )
            sent = c is not None and c.state is S.RUNNING
            if c is not None and sent:
                t = time.monotonic()
                cid = self._bridge.robot.set_prescription(c.token, robot_prescription(new))
                self._bridge.await_ack(
                    cid, t, EventKind.PRESCRIPTION, "the robot refused the prescription"
                )
            try:
                previous = self._write(
                    session_id, new, state=state, actor=actor, user_id=user_id, sent=sent
                )
            except BaseException:
                if c is not None and sent:
                    self._restore(c)
                raise
            if c is not None:
                c.prescription_id = new.id
            _log.info("session %s: prescription v%s -> v%s", session_id, previous, new.version)
            return new

    def _write(
        self,
        session_id: uuid.UUID,
        new: Prescription,
        *,
        state: SessionState,
        actor: str,
        user_id: uuid.UUID,
        sent: bool,
    ) -> int | None:
        """Write ``new`` as the active version (the previous one retired), point the session
        at it, log and audit it; returns the previous session prescription's version."""
        with self._db.writer() as s:
            row = s.get(TherapySession, session_id)
            if row is None or row.state is not state:
                raise SessionConflictError("the session changed meanwhile (aborted?)")
            old = s.get(Prescription, row.prescription_id)
            new.version = (
                s.scalar(
                    select(func.coalesce(func.max(Prescription.version), 0)).where(
                        Prescription.patient_id == new.patient_id
                    )
                )
                or 0
            ) + 1
            retired = s.scalars(
                select(Prescription).where(
                    Prescription.patient_id == new.patient_id,
                    Prescription.status == PrescriptionStatus.ACTIVE,
                )
            ).all()
            for r in retired:
                r.status = PrescriptionStatus.RETIRED
            s.add(new)
            s.flush()
            row.prescription_id = new.id
            version = None if old is None else old.version
            s.add(
                SessionEvent(
                    session_id=session_id,
                    source="service",
                    kind="prescription",
                    message=f"prescription v{version} → v{new.version} "
                    f"({new.request['method']}) by {actor}"
                    + ("; sent to the control process (ramped)" if sent else ""),
                )
            )
            audit.record(
                s,
                actor_id=user_id,
                actor=actor,
                action="prescription.create",
                patient_id=new.patient_id,
                target=f"prescription {new.id}",
                to_value={
                    "version": new.version,
                    "status": str(new.status),
                    "feasible": new.feasible,
                    "request": new.request,
                    "session": str(session_id),
                },
            )
            audit.record(
                s,
                actor_id=user_id,
                actor=actor,
                action="prescription.activate",
                patient_id=new.patient_id,
                target=f"prescription {new.id}",
                from_value={"active_versions": sorted(r.version for r in retired)},
                to_value={"status": str(new.status), "version": new.version},
            )
            return version

    def _restore(self, c: Holding) -> None:
        """Best effort after a failed write: render the session's stored version again."""
        try:
            with self._db.reader() as s:
                row = s.get(TherapySession, c.session_id)
                rx = None if row is None else s.get(Prescription, row.prescription_id)
            if rx is not None:
                self._bridge.robot.set_prescription(c.token, robot_prescription(rx))
        except Exception:  # noqa: BLE001 - best effort, logged: the session runs on
            _log.exception("could not restore the stored prescription of session %s", c.session_id)
