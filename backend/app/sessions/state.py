"""The session state machine and the control lease, as values (layer: backend app).

Pure: the transition table, the one check of a transition, the record of the session that
holds the robot (:class:`Holding`) and its lease. No I/O, no threads: :mod:`.machine` runs the
transitions against the database and the control process.

A new transition is one member of :class:`Transition` with its row of :data:`ACTIONS` (here)
and, when it sends the control process something, one branch of
:meth:`.machine.SessionMachine._act`.
"""

from __future__ import annotations

import enum
import time
import uuid
from dataclasses import dataclass, field

from backend.app.db.models import SessionState
from backend.app.robot import FaultCode
from backend.app.sessions.errors import SessionConflictError
from backend.app.sessions.recorder import Recording
from backend.app.sessions.runs import OpenRun
from backend.control.messages import REVOKES_CALIBRATION as _REVOKES

__all__ = [
    "ACTIONS",
    "ACTIVE",
    "ARMED_STATES",
    "ENDS_EXERCISE",
    "REVOKES_CALIBRATION",
    "STOP_OR_ABORT",
    "ControlView",
    "Holding",
    "Interruption",
    "Outcome",
    "SessionConflictError",
    "Transition",
    "check_transition",
    "interruption_of",
]

S = SessionState
ACTIVE = frozenset({S.CALIBRATED, S.ARMED, S.RUNNING, S.PAUSED, S.STOPPED})
"""The states of a session that holds the robot."""
ARMED_STATES = frozenset({S.ARMED, S.RUNNING, S.PAUSED})
"""The states in which the arm must be armed (else the session stops or aborts)."""


class Interruption(enum.StrEnum):
    """What ended motion, or the session, without the therapist asking."""

    ESTOP = "estop"
    """A software e-stop (dashboard, 3D view, REST) or the device's e-stop input."""
    FAULT = "fault"
    """A latched fault of the control process (motor, bus, limit, overrun, …)."""
    SAFE_STATE = "safe_state"
    """The control process went to its safe state without an alarm."""
    HEARTBEAT_LOST = "heartbeat_lost"
    """The control process stopped hearing from the service (its own watchdog)."""
    LEASE_LOST = "lease_lost"
    """The controlling page stopped heartbeating (closed, frozen, taken over by another)."""
    CONTROL_PROCESS_LOST = "control_process_lost"
    """The control process died or was replaced: its calibration and state are gone."""
    SERVICE_STOPPED = "service_stopped"
    """The service stopped (the end of the power cycle)."""


class Outcome(enum.StrEnum):
    """What an :class:`Interruption` does to the session."""

    STOP = "stop"
    """Motion ends; the session stays (``stopped``), holding the robot and recording:
    acknowledge, arm, resume."""
    ABORT = "abort"
    """The session ends (``aborted``): it cannot be resumed."""


STOP_OR_ABORT: dict[Interruption, Outcome] = {
    Interruption.ESTOP: Outcome.STOP,
    Interruption.FAULT: Outcome.STOP,
    Interruption.SAFE_STATE: Outcome.STOP,
    Interruption.HEARTBEAT_LOST: Outcome.ABORT,
    Interruption.LEASE_LOST: Outcome.ABORT,
    Interruption.CONTROL_PROCESS_LOST: Outcome.ABORT,
    Interruption.SERVICE_STOPPED: Outcome.ABORT,
}
"""Which interruptions stop a session (it resumes in place) and which abort it (the README
has the same table). Abort is for what cannot be resumed: nobody (or another page) controls
the arm any more, or the control process that knew its calibration is gone."""

REVOKES_CALIBRATION = frozenset(_REVOKES)
"""Faults after which a stopped session must calibrate again before it arms: the motor may
have reset or lost power (missed replies, bus off, a failed enable), reported an error (an
encoder fault among them), or its position reply could not be trusted (a decode error). The
control process revokes its calibration on the same faults. Every other fault (e-stop,
limits, overruns, over-temperature, transmit/receive failures, error frames) leaves the
joints' zero as it was: calibration holds for the power cycle."""


def interruption_of(codes: frozenset[FaultCode] | set[FaultCode]) -> Interruption:
    """The interruption a set of latched fault codes means (empty: the bare safe state).

    The control process's lost heartbeat wins (the service lost its hold), then the e-stop,
    then any other fault."""
    if FaultCode.HEARTBEAT_LOST in codes:
        return Interruption.HEARTBEAT_LOST
    if FaultCode.ESTOP in codes:
        return Interruption.ESTOP
    return Interruption.FAULT if codes else Interruption.SAFE_STATE


class Transition(enum.StrEnum):
    """Every session transition (the routes' typed action)."""

    CALIBRATE = "calibrate"
    RECOVER = "recover"
    ARM = "arm"
    START = "start"
    PAUSE = "pause"
    RESUME = "resume"
    END = "end"


T = Transition
ACTIONS: dict[Transition, tuple[frozenset[SessionState], SessionState]] = {
    T.CALIBRATE: (frozenset({S.CREATED, S.CALIBRATED, S.STOPPED}), S.CALIBRATED),
    T.RECOVER: (frozenset({S.CALIBRATED, S.STOPPED}), S.CALIBRATED),
    T.ARM: (frozenset({S.CALIBRATED}), S.ARMED),
    T.START: (frozenset({S.ARMED}), S.RUNNING),
    T.PAUSE: (frozenset({S.RUNNING}), S.PAUSED),
    T.RESUME: (frozenset({S.PAUSED, S.ARMED}), S.RUNNING),
    T.END: (frozenset({S.CREATED}) | ACTIVE, S.ENDED),
}
"""Every transition: the states it is allowed from, and the state it leads to.

A stopped session: ``recover`` acknowledges the alarm (calibration held), or, when the fault
revoked calibration (:data:`REVOKES_CALIBRATION`), ``calibrate`` acknowledges it and confirms
calibration again (``recover`` then refuses, saying so); ``arm``, then ``resume`` (from armed:
a session that had started) continues the same session and its recording."""
ENDS_EXERCISE = {T.PAUSE: "paused", T.END: "ended"}
"""Transitions that end the running exercise, and how its end reason says it."""


def check_transition(action: Transition | str, state: SessionState) -> SessionState:
    """The state ``action`` leads to from ``state``.

    Raises:
        SessionConflictError: not allowed from ``state`` (the message lists where it is).
        ValueError: no such transition.
    """
    allowed, target = ACTIONS[Transition(action)]
    if state not in allowed:
        raise SessionConflictError(
            f"cannot {action} a session that is {state} (allowed from: "
            + ", ".join(sorted(str(a) for a in allowed))
            + ")"
        )
    return target


@dataclass
class Holding:
    """The session that holds the robot: its lease, its recording and its open exercise run.

    Attributes:
        token: the lease token every command to the control process carries.
        holder: the client (a principal's credential id) that calibrated; only it controls.
        holder_user: that client's user.
        lease_expires_s: when the lease runs out without a heartbeat, ``time.monotonic``.
        state: the session's state (as last committed).
        therapist_id: the patient's therapist (who may see the session besides admins and
            researchers).
        last_heartbeat_s: when the service last sent the control process a heartbeat.
        prescription_id: the session's current prescription version.
    """

    session_id: uuid.UUID
    patient_id: uuid.UUID
    token: str
    holder: str
    holder_user: uuid.UUID
    lease_expires_s: float
    state: SessionState
    recording: Recording
    therapist_id: uuid.UUID | None = None
    last_heartbeat_s: float = 0.0
    prescription_id: uuid.UUID | None = None
    run: OpenRun = field(default_factory=OpenRun)
    needs_calibration: bool = False
    """The fault that stopped the session revoked calibration: calibrate before arming."""
    workspace_since_s: float | None = None
    """Recording the patient's workspace since then (the control process's clock), or None."""

    def holds(self, holder: str, now_s: float) -> bool:
        """Whether ``holder`` holds the lease at ``now_s`` (monotonic s)."""
        return self.holder == holder and now_s <= self.lease_expires_s

    def renew(self, timeout_s: float, now_s: float) -> None:
        """The lease now runs ``timeout_s`` from ``now_s``."""
        self.lease_expires_s = now_s + timeout_s

    def lease_lost(self, now_s: float) -> bool:
        """Whether the lease ran out (no heartbeat from the holder in time)."""
        return now_s > self.lease_expires_s

    def heartbeat_due(self, period_s: float, now_s: float) -> bool:
        """Whether the control process should get a heartbeat now (every ``period_s``)."""
        return now_s - self.last_heartbeat_s >= period_s * 0.9

    def view(self) -> ControlView:
        return ControlView(
            self.session_id,
            self.state,
            self.holder_user,
            max(0.0, self.lease_expires_s - time.monotonic()),
            self.prescription_id,
            self.therapist_id,
        )


@dataclass(frozen=True)
class ControlView:
    """A read-only view of the session that holds the robot."""

    session_id: uuid.UUID
    state: SessionState
    holder_user: uuid.UUID
    lease_remaining_s: float
    prescription_id: uuid.UUID | None = None
    """The session's current prescription version (changes with ``change_prescription``)."""
    therapist_id: uuid.UUID | None = None
    """The patient's therapist."""
