"""The session state machine run against the database and the control process: the
transitions, the control lease and its watchdog (layer: backend app).

States: created → calibrated → armed → running ⇄ paused → ended; any active state → aborted on
a fault, an e-stop, or the loss of the control lease (:mod:`.state` holds the table). One
session at a time holds the robot: from *calibrate* on, the client that calibrated holds the
**control lease**, renewed by its heartbeats; :meth:`SessionMachine.tick` (the pump, every
``pump_period_s``) sends the control process a heartbeat every ``control_heartbeat_period_s``
while the lease runs, and when it runs out stops heartbeating and disarms, so the control
process goes to its safe state even if the service itself hangs.

Every request that changes the session holding the robot holds :attr:`SessionMachine.lock`.
"""

from __future__ import annotations

import logging
import secrets
import threading
import time
import uuid
from typing import TYPE_CHECKING

from backend.app import audit
from backend.app.db import Database
from backend.app.db.models import (
    Patient,
    Prescription,
    SessionEvent,
    SessionState,
    TherapySession,
    utcnow,
)
from backend.app.recording import Chunker
from backend.app.robot import (
    STIFFNESS_MODES,
    ControlMode,
    RobotEvent,
    RobotLimits,
    RobotUnavailableError,
)
from backend.app.sessions.bridge import ControlBridge, Quiet
from backend.app.sessions.errors import SessionConflictError
from backend.app.sessions.prescription import pair, robot_prescription
from backend.app.sessions.recorder import Recorder, Recording
from backend.app.sessions.runs import ExerciseRuns, end_run, note_status
from backend.app.sessions.state import (
    ACTIVE,
    ARMED_STATES,
    ENDS_EXERCISE,
    ControlView,
    Holding,
    Transition,
    check_transition,
)
from backend.app.settings import Settings

if TYPE_CHECKING:
    from backend.app.sessions.outcomes import OutcomesWorker
    from backend.app.sessions.writer import Writer

__all__ = ["SessionMachine"]

_log = logging.getLogger(__name__)

S = SessionState
T = Transition


class SessionMachine:
    """The session that holds the robot, its transitions and its lease."""

    def __init__(
        self,
        settings: Settings,
        db: Database,
        bridge: ControlBridge,
        *,
        writer: Writer,
        recorder: Recorder,
        runs: ExerciseRuns,
        outcomes: OutcomesWorker,
    ) -> None:
        self._settings = settings
        self._db = db
        self._bridge = bridge
        self._robot = bridge.robot
        self._writer = writer
        self._recorder = recorder
        self._runs = runs
        self._outcomes = outcomes
        self.lock = threading.RLock()
        """Held by every request that changes the session holding the robot."""
        self._current: Holding | None = None
        self._last_holder: uuid.UUID | None = None
        self.pump_period_s = min(0.05, settings.control_heartbeat_period_s)
        bridge.listen(self._record_events)

    # ------------------------------------------------------------------ queries

    @property
    def current(self) -> Holding | None:
        """The session that holds the robot now (read without the lock: a snapshot)."""
        return self._current

    def control(self) -> ControlView | None:
        c = self._current
        return None if c is None else c.view()

    def holds_lease(self, holder: str) -> bool:
        c = self._current
        return c is not None and c.holds(holder, time.monotonic())

    def last_holder(self) -> uuid.UUID | None:
        return None if self._current is not None else self._last_holder

    def holder_control(self, session_id: uuid.UUID, holder: str) -> Holding:
        """The session's holding, if ``holder`` holds its lease.

        Raises:
            SessionConflictError: the session does not hold the robot, or another client
                holds its lease.
        """
        c = self._current
        if c is None or c.session_id != session_id:
            raise SessionConflictError("this session does not hold the robot (calibrate it first)")
        if c.holder != holder:
            raise SessionConflictError(
                "another client holds the control lease of this session; only the client that "
                "calibrated it may control it"
            )
        return c

    def state_of(self, session_id: uuid.UUID) -> tuple[SessionState, uuid.UUID]:
        """The session's stored state and its patient.

        Raises:
            SessionConflictError: the session no longer exists.
        """
        with self._db.reader() as s:
            row = s.get(TherapySession, session_id)
            if row is None:
                raise SessionConflictError("the session no longer exists")
            return row.state, row.patient_id

    # ------------------------------------------------------------------ transitions

    def transition(
        self, session_id: uuid.UUID, action: str, *, holder: str, user_id: uuid.UUID, actor: str
    ) -> SessionState:
        """See :meth:`backend.app.sessions.SessionManager.transition`."""
        move = Transition(action)
        with self.lock:
            with self._db.reader() as s:
                row = s.get(TherapySession, session_id)
                if row is None:
                    raise SessionConflictError("the session no longer exists")
                state = row.state
                patient = s.get(Patient, row.patient_id)
                rx = s.get(Prescription, row.prescription_id)
            target = check_transition(move, state)
            c: Holding | None
            note = ""
            if move is T.CALIBRATE:
                if patient is None:
                    raise SessionConflictError("the session's patient no longer exists")
                c = self._calibrate(session_id, patient, holder=holder, user_id=user_id)
                c.prescription_id = None if rx is None else rx.id
            elif move is T.END and state is S.CREATED:
                c = None
            else:
                c = self.holder_control(session_id, holder)
                note = self._act_ending_exercise(c, move, rx, actor)
            self._commit(session_id, state, target, actor, user_id, move.value, note)
            if c is not None:
                c.state = target
                if target is S.ENDED:
                    self.release_locked(c)
        if target is S.ENDED:
            # The session's last chunk is written before "end" answers: a download started
            # right after it has the whole recording.
            self._writer.flush()
            self._outcomes.put(session_id)
        return target

    def _act_ending_exercise(
        self, c: Holding, action: Transition, rx: Prescription | None, actor: str
    ) -> str:
        # taken first: the control process's own "exercise stopped" event must not close
        # the run with its reason before the session's is written
        run_id = self._runs.take(c.run) if action in ENDS_EXERCISE else None
        if run_id is not None:
            note_status(c.run, self._robot.latest())
        try:
            note = self._act(c, action, rx)
        except BaseException:
            self._runs.restore(c.run, run_id)
            raise
        if run_id is not None:
            reason = f"session {ENDS_EXERCISE[action]} by {actor}"
            self._runs.write_end(run_id, reason, c.run.exercise_status)
        return note

    def heartbeat(self, session_id: uuid.UUID, *, holder: str) -> float:
        """Renew the lease; returns the seconds it now runs."""
        with self.lock:
            c = self.holder_control(session_id, holder)
            c.renew(self._settings.lease_timeout_s, time.monotonic())
            return self._settings.lease_timeout_s

    def _calibrate(
        self, session_id: uuid.UUID, patient: Patient, *, holder: str, user_id: uuid.UUID
    ) -> Holding:
        if self._current is not None:
            raise SessionConflictError(
                f"the robot is in use by session {self._current.session_id}: end it first"
            )
        if not self._robot.available:
            raise RobotUnavailableError("the control process is not running")
        token = secrets.token_urlsafe(24)
        self._bridge.acquire_lease(token, period_s=self.pump_period_s)
        limits = RobotLimits(
            force_max_n=patient.force_max_n,
            q_min_rad=None if patient.q_min_rad is None else pair(patient.q_min_rad),
            q_max_rad=None if patient.q_max_rad is None else pair(patient.q_max_rad),
        )
        c = Holding(
            session_id=session_id,
            patient_id=patient.id,
            token=token,
            holder=holder,
            holder_user=user_id,
            lease_expires_s=time.monotonic() + self._settings.lease_timeout_s,
            state=S.CREATED,
            recording=Recording(Chunker(self._settings.chunk_period_s)),
            therapist_id=patient.therapist_id,
        )
        self._current = c
        try:
            t1 = time.monotonic()
            sent = (self._robot.set_limits(token, limits), self._robot.confirm_calibration(token))
            self._bridge.await_state(
                sent, t1, lambda st: st.calibrated, "calibration was not confirmed"
            )
        except BaseException:
            self._current = None
            raise
        return c

    def _act(self, c: Holding, action: Transition, rx: Prescription | None) -> str:
        """Send the control process what ``action`` needs and wait for it; returns the note
        the session event keeps."""
        t = time.monotonic()
        r, wait = self._robot, self._bridge.await_state
        if action is T.RECOVER:
            cid = r.recover(c.token)
            wait((cid,), t, lambda st: not st.alarms, "the faults were not acknowledged")
            return "faults acknowledged"
        if action is T.ARM:
            st = r.latest()
            if st is not None and st.alarms:
                raise SessionConflictError(
                    "the motors cannot be armed while an alarm is active ("
                    + "; ".join(a.message for a in st.alarms)
                    + "): acknowledge the alarms first"
                )
            cid = r.arm(c.token)
            wait((cid,), t, lambda st: st.armed, "the control process refused to arm")
            return "armed"
        if action in (T.START, T.RESUME):
            if rx is None:
                raise SessionConflictError("the session has no prescription")
            cid = r.set_prescription(c.token, robot_prescription(rx))
            wait((cid,), t, lambda st: st.mode in STIFFNESS_MODES, "the prescription was refused")
            return f"prescription v{rx.version} ({rx.request['method']})"
        if action is T.PAUSE:
            cid = r.hold(c.token)
            wait(
                (cid,),
                t,
                lambda st: st.mode is ControlMode.HOLD,
                "the control process did not pause",
            )
            return "holding the current pose"
        if action is T.END:
            with Quiet():
                r.disarm(c.token)
            return "disarmed"
        raise ValueError(action)

    # ------------------------------------------------------------------ persistence

    def _commit(
        self,
        session_id: uuid.UUID,
        from_state: SessionState,
        to_state: SessionState,
        actor: str,
        user_id: uuid.UUID | None,
        action: str,
        note: str,
    ) -> None:
        with self._db.writer() as s:
            row = s.get(TherapySession, session_id)
            if row is None or row.state is not from_state:
                raise SessionConflictError("the session changed meanwhile (aborted?)")
            row.state = to_state
            now = utcnow()
            if to_state is S.RUNNING and row.started_at is None:
                row.started_at = now
            if to_state in (S.ENDED, S.ABORTED):
                row.ended_at = now
            s.add(
                SessionEvent(
                    session_id=session_id,
                    source="service",
                    kind=action,
                    message=f"{from_state} → {to_state} by {actor}" + (f": {note}" if note else ""),
                )
            )
            audit.record(
                s,
                actor_id=user_id,
                actor=actor,
                action=f"session.{action}",
                patient_id=row.patient_id,
                target=f"session {session_id}",
                from_value={"state": str(from_state)},
                to_value={"state": str(to_state)},
            )

    def abort_locked(
        self,
        c: Holding,
        reason: str,
        *,
        interrupted: bool = False,
        actor: str = "system",
        actor_id: uuid.UUID | None = None,
    ) -> None:
        """Abort the session (the caller holds :attr:`lock`): release the robot, close the
        open exercise run, mark the session aborted, queue its outcomes."""
        from_state = c.state
        run_id = self._runs.take(c.run)
        if run_id is not None:
            note_status(c.run, self._robot.latest())
        self.release_locked(c)
        with self._db.writer() as s:
            if run_id is not None:
                end_run(s, run_id, f"session aborted: {reason}", c.run.exercise_status)
            row = s.get(TherapySession, c.session_id)
            if row is None or row.state not in ACTIVE:
                return
            row.state = S.ABORTED
            row.abort_reason = reason[:500]
            row.interrupted = interrupted
            row.ended_at = utcnow()
            s.add(
                SessionEvent(
                    session_id=c.session_id, source="service", kind="aborted", message=reason
                )
            )
            audit.record(
                s,
                actor_id=actor_id,
                actor=actor,
                action="session.abort",
                patient_id=row.patient_id,
                target=f"session {c.session_id}",
                from_value={"state": str(from_state)},
                to_value={"state": str(S.ABORTED), "reason": reason[:200]},
            )
        self._outcomes.put(c.session_id)
        _log.warning("session %s aborted: %s", c.session_id, reason)

    def release_locked(self, c: Holding) -> None:
        """Stop controlling: flush the recording, stop heartbeating (the lease runs out)."""
        if self._current is not c:
            return
        self._recorder.finish(c.session_id, c.recording)
        if self._robot.simulated:
            with Quiet():  # the virtual patient's hand lets go with the session
                self._robot.set_external_force(c.token, (0.0, 0.0))
        self._current = None
        self._last_holder = c.session_id

    def shutdown(self) -> None:
        """Disarm and close the active session (aborted: the service stopped)."""
        with self.lock:
            c = self._current
            if c is not None:
                with Quiet():
                    self._robot.disarm(c.token)
                self.abort_locked(c, "the service stopped during the session", interrupted=True)

    # ------------------------------------------------------------------ the pump

    def _record_events(self, events: list[RobotEvent]) -> None:
        c = self._current
        if c is not None:
            self._recorder.events(c.session_id, events)
            self._runs.note_events(c.run, events)

    def tick(self) -> None:
        """One pump cycle: drain the control process's events and black box, keep the lease
        (heartbeat, or abort when it ran out), track the exercise, abort on a fault."""
        self._bridge.drain()
        c = self._current
        self._recorder.drain(
            None if c is None else c.session_id, None if c is None else c.recording
        )
        if c is None:
            return
        now = time.monotonic()
        if c.lease_lost(now):
            with self.lock:
                if self._current is c:
                    with Quiet():
                        self._robot.disarm(c.token)
                    self.abort_locked(
                        c,
                        "control lease lost: no heartbeat from the controlling client for "
                        f"{self._settings.lease_timeout_s:.1f} s; the arm went to the safe state",
                    )
            return
        if c.heartbeat_due(self._settings.control_heartbeat_period_s, now):
            with Quiet():
                self._robot.heartbeat(c.token)
            c.last_heartbeat_s = now
        if c.state in ARMED_STATES:
            self._watch_armed(c)

    def _watch_armed(self, c: Holding) -> None:
        st = self._robot.latest()
        self._runs.track(c.run, st)
        problem = None
        if not self._robot.available:
            problem = "the control process stopped"
        elif st is not None and st.alarms:
            problem = "fault: " + "; ".join(f"{a.code}: {a.message}" for a in st.alarms)
        elif st is not None and not st.armed:
            problem = "the control process disarmed (safe state)"
        if problem and self.lock.acquire(blocking=False):
            try:
                if self._current is c and c.state in ARMED_STATES:
                    self.abort_locked(c, problem)
            finally:
                self.lock.release()
