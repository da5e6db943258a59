"""Helpers of the session-package tests: seeded rows, and a scripted control process behind
the robot port (it answers every command at once, by its id, as the supervisor does)."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from backend.app.control_watch import LinkState
from backend.app.db import Database
from backend.app.db.models import (
    AffectedSide,
    Patient,
    Prescription,
    PrescriptionStatus,
    Role,
    SessionState,
    TherapySession,
    User,
)
from backend.app.robot import (
    CommandId,
    ControlMode,
    EventKind,
    FaultCode,
    Refusal,
    RobotAlarm,
    RobotEvent,
    RobotLink,
    RobotState,
)
from backend.control.messages import new_command_id

REQUEST: dict[str, Any] = {
    "q_rad": [0.5236, 0.5236],
    "method": "hybrid",
    "displacement_m": [0.0, 0.02],
}
RESULT: dict[str, Any] = {
    "target_k_n_per_m": [[800.0, 0.0], [0.0, 800.0]],
    "k_theta_nm_per_rad": [60.0, 45.0],
    "kd_nms_per_rad": [1.5, 1.0],
}


def seed_session(db: Database, state: SessionState = SessionState.RUNNING) -> TherapySession:
    """A therapist, a patient, a prescription and a session in ``state``."""
    with db.writer() as s:
        user = User(username=f"t-{uuid.uuid4().hex[:8]}", password_hash="x", role=Role.THERAPIST)
        s.add(user)
        s.flush()
        patient = Patient(
            code=uuid.uuid4().hex[:8], therapist_id=user.id, affected_side=AffectedSide.LEFT
        )
        s.add(patient)
        s.flush()
        rx = Prescription(
            patient_id=patient.id,
            version=1,
            status=PrescriptionStatus.ACTIVE,
            request=REQUEST,
            result=RESULT,
            feasible=True,
            created_by=user.id,
        )
        s.add(rx)
        s.flush()
        session = TherapySession(
            patient_id=patient.id,
            prescription_id=rx.id,
            therapist_id=user.id,
            state=state,
            versions={},
            limits={},
        )
        s.add(session)
        s.flush()
        s.expunge(session)
        return session


STATE = RobotState(
    t_monotonic_s=0.0,
    cycle=0,
    q_rad=(0.5236, 0.5236),
    qd_rad_per_s=(0.0, 0.0),
    tau_nm=(0.0, 0.0),
    p_m=(0.0, 0.3),
    force_n=(0.0, 0.0),
    kp_nm_per_rad=(0.0, 0.0),
    kd_nms_per_rad=(0.0, 0.0),
    commanded_k_n_per_m=None,
    mode=ControlMode.SAFE,
    ramp_progress=0.0,
    armed=False,
    calibrated=False,
    lease_held=False,
    alarms=(),
    simulated=False,
    loop_rate_hz=500.0,
    loop_overruns=0,
    loop_cycles=0,
)


class ScriptedControl:
    """The robot port over a scripted control process: every command is answered at once
    (its acknowledgement or refusal carries its id) and the next snapshot reflects it.

    ``refuse`` maps a command name to the refusal it gets; ``latched`` faults make ARM refuse.
    """

    available = True
    simulated = False

    def __init__(self) -> None:
        self._link = RobotLink(LinkState.OK)
        self._link_listeners: list[Callable[[RobotLink], None]] = []
        self._lock = threading.Lock()
        self._events: list[RobotEvent] = []
        self._seq = 0
        self.state = STATE
        self.lease: str | None = None
        self.sent: list[str] = []
        self.refuse: dict[str, tuple[Refusal, str]] = {}

    # the control process's side

    def _emit(self, kind: EventKind, message: str, cid: CommandId | None, **kw: Any) -> None:
        self._seq += 1
        self._events.append(RobotEvent(self._seq, time.monotonic(), kind, message, None, cid, **kw))

    def _snapshot(self, **changes: Any) -> None:
        self.state = replace(self.state, t_monotonic_s=time.monotonic() + 1e-6, **changes)

    def _command(self, name: str, token: str, ack: EventKind | None, **changes: Any) -> CommandId:
        cid = new_command_id()
        with self._lock:
            self.sent.append(name)
            refusal = self.refuse.get(name)
            if refusal is None and name != "Heartbeat" and token != self.lease:
                refusal = (Refusal.NO_LEASE, "the session does not hold the control lease")
            if refusal is not None:
                self._emit(
                    EventKind.COMMAND_REJECTED, f"{name}: {refusal[1]}", cid, refusal=refusal[0]
                )
                return cid
            if ack is not None:
                self._emit(ack, name.lower(), cid)
            self._snapshot(**changes)
        return cid

    def latch(self, code: FaultCode, message: str) -> None:
        with self._lock:
            self._emit(EventKind.FAULT, message, None)
            self._snapshot(armed=False, alarms=(RobotAlarm(code, message),), mode=ControlMode.SAFE)

    def lose(self, cause: str) -> None:
        """The control process ends: what the supervision reports (``ControlWatch``)."""
        self.available = False
        self._link = RobotLink(LinkState.BACKOFF, failures=1, cause=cause, restart_at_s=0.0)
        for listener in self._link_listeners:
            listener(self._link)

    # the port

    def link(self) -> RobotLink:
        return self._link

    def estop_flag(self) -> None:
        return None

    def watch_link(self, listener: Callable[[RobotLink], None]) -> None:
        self._link_listeners.append(listener)

    def heartbeat(self, token: str) -> CommandId:
        if self.lease is None:
            self.lease = token
            return self._command("Heartbeat", token, EventKind.LEASE_ACQUIRED, lease_held=True)
        return self._command("Heartbeat", token, None)

    def set_limits(self, token: str, _limits: object) -> CommandId:
        return self._command("SetLimits", token, EventKind.LIMITS)

    def confirm_calibration(self, token: str) -> CommandId:
        return self._command(
            "ConfirmCalibration", token, EventKind.CALIBRATION_CONFIRMED, calibrated=True
        )

    def arm(self, token: str) -> CommandId:
        if self.state.alarms:
            self.refuse.setdefault("Arm", (Refusal.FAULTS_LATCHED, "faults are latched"))
        return self._command("Arm", token, EventKind.ARMED, armed=True, mode=ControlMode.HOLD)

    def release(self, token: str) -> CommandId:
        if token != self.lease:
            return new_command_id()  # as the control process: already gone is no error
        cid = self._command(
            "ReleaseLease",
            token,
            EventKind.LEASE_RELEASED,
            armed=False,
            mode=ControlMode.SAFE,
            lease_held=False,
        )
        if token == self.lease:
            self.lease = None
        return cid

    def hold(self, token: str) -> CommandId:
        return self._command("Hold", token, EventKind.MODE, mode=ControlMode.HOLD)

    def disarm(self, token: str) -> CommandId:
        return self._command(
            "Disarm", token, EventKind.DISARMED, armed=False, mode=ControlMode.SAFE
        )

    def set_prescription(self, token: str, _p: object) -> CommandId:
        return self._command(
            "SetPrescription", token, EventKind.PRESCRIPTION, mode=ControlMode.STIFFNESS_HYBRID
        )

    def recover(self, token: str) -> CommandId:
        return self._command("Recover", token, EventKind.FAULTS_ACKNOWLEDGED, alarms=())

    def estop(self, token: str, source: str) -> CommandId:
        cid = self._command("EStop", self.lease or "", None)
        self.latch(FaultCode.ESTOP, f"e-stop from {source}")
        return cid

    def set_external_force(self, token: str, _f: object) -> CommandId:
        return self._command("SetExternalForce", token, None)

    def latest(self) -> RobotState | None:
        return self.state

    def drain_events(self) -> list[RobotEvent]:
        with self._lock:
            out, self._events = self._events, []
        return out

    def drain_blackbox(self) -> list[NDArray[np.void]]:
        return []
