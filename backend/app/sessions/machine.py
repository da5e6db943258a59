"""The session state machine run against the database and the control process: the
transitions, the control lease and its watchdog (layer: backend app).

States: created → calibrated → armed → running ⇄ paused → ended. An e-stop or a fault ends
motion, not the session: it goes to *stopped* (still holding the robot and recording) and the
therapist acknowledges, arms and resumes it; what cannot be resumed aborts it (the lease lost,
the control process gone, the service stopping): :data:`.state.STOP_OR_ABORT`. :mod:`.state`
holds the tables. One
session at a time holds the robot: from *calibrate* on, the client that calibrated holds the
**control lease**, renewed by its heartbeats; :meth:`SessionMachine.tick` (the pump, every
``pump_period_s``) sends the control process a heartbeat every ``control_heartbeat_period_s``
while the lease runs, and when it runs out stops heartbeating and disarms, so the control
process goes to its safe state even if the service itself hangs.

Every request that changes the session holding the robot holds :attr:`SessionMachine.lock`.
"""

from __future__ import annotations

import logging
import math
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
    DeviceEStopState,
    RobotAlarm,
    RobotEvent,
    RobotLimits,
    RobotLink,
    RobotState,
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
    REVOKES_CALIBRATION,
    STOP_OR_ABORT,
    ControlView,
    Holding,
    Interruption,
    Outcome,
    Transition,
    check_transition,
    interruption_of,
)
from backend.app.settings import Settings

if TYPE_CHECKING:
    from backend.app.sessions.outcomes import OutcomesWorker
    from backend.app.sessions.writer import Writer

__all__ = ["SessionMachine", "alarm_words", "lost_reason"]

_log = logging.getLogger(__name__)

S = SessionState
T = Transition

_LOST_LOCK_S = 5.0
"""How long the supervision waits for the session lock (a request's wait for the control
process ends at once when it is gone: ``ControlBridge``)."""


def lost_reason(link: RobotLink) -> str:
    """The abort reason when the control process ended (the session event, the alarm)."""
    return (
        f"the control process {link.cause or 'stopped'}: no more commands reach the motors; "
        "a new control process is being started — start a new session and calibrate again"
    )


def alarm_words(alarms: tuple[RobotAlarm, ...] | list[RobotAlarm]) -> str:
    """The latched alarms as one line for people (their messages, each once)."""
    seen: list[str] = []
    for a in alarms:
        if a.message not in seen:
            seen.append(a.message)
    return "; ".join(seen) or "the arm went to its safe state"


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
        self.estop_sent_s: float | None = None
        """When the service last sent an e-stop whose stop it records itself (naming who
        pressed it): meanwhile the pump leaves that stop to it."""
        self.pump_period_s = min(0.05, settings.control_heartbeat_period_s)
        bridge.listen(self._record_events)
        self._robot.watch_link(self.control_lost)
        self._held_restarts = 0
        """The control link's restart count when the current session took the robot."""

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
                started = row.started_at is not None
                patient = s.get(Patient, row.patient_id)
                rx = s.get(Prescription, row.prescription_id)
            target = check_transition(move, state)
            c, note, fresh = self._run_move(
                session_id, move, state, patient, rx, started, holder, user_id, actor
            )
            try:
                self._commit(session_id, state, target, actor, user_id, move.value, note)
            except BaseException:
                if fresh and c is not None:  # ended meanwhile: the robot is not kept
                    with Quiet():
                        self._robot.disarm(c.token)
                    self.release_locked(c)
                raise
            if c is not None:
                c.state = target
                if move is T.CALIBRATE:
                    c.needs_calibration = False
                if target is S.ENDED:
                    self.release_locked(c)
        if target is S.ENDED:
            # The session's last chunk is written before "end" answers: a download started
            # right after it has the whole recording.
            self._writer.flush()
            self._outcomes.put(session_id)
        return target

    def _run_move(
        self,
        session_id: uuid.UUID,
        move: Transition,
        state: SessionState,
        patient: Patient | None,
        rx: Prescription | None,
        started: bool,
        holder: str,
        user_id: uuid.UUID,
        actor: str,
    ) -> tuple[Holding | None, str, bool]:
        """Do what ``move`` needs before it is committed: (the holding, the event's note,
        whether the holding is new)."""
        if move is T.CALIBRATE and state is S.CREATED:
            if patient is None:
                raise SessionConflictError("the session's patient no longer exists")
            c = self._calibrate(session_id, patient, holder=holder, user_id=user_id)
            c.prescription_id = None if rx is None else rx.id
            return c, "", True
        if move is T.END and state is S.CREATED:
            return None, "", False
        c = self.holder_control(session_id, holder)
        self._check_resumable(c, move, state, started=started)
        return c, self._act_ending_exercise(c, move, rx, actor), False

    @staticmethod
    def _check_resumable(
        c: Holding, move: Transition, state: SessionState, *, started: bool
    ) -> None:
        """The checks of the way back from a stop that the transition table cannot say."""
        if c.needs_calibration and move is T.RECOVER:
            raise SessionConflictError(
                "the fault that stopped the session may have moved the joints' zero: "
                "calibrate again (this also acknowledges the alarm), then arm"
            )
        if c.needs_calibration and move is T.ARM:
            raise SessionConflictError(
                "the fault that stopped the session may have moved the joints' zero: "
                "calibrate again before arming"
            )
        if move is T.RESUME and state is S.ARMED and not started:
            raise SessionConflictError("this session has not started yet: start it")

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

    def _in_use_message(self, c: Holding) -> str:
        """Why another session cannot take the robot, in the therapist's words."""
        with self._db.reader() as s:
            patient = s.get(Patient, c.patient_id)
        who = "another session" if patient is None else f"the session of patient {patient.code}"
        left_s = c.lease_expires_s - time.monotonic()
        return (
            f"the robot is in use by {who}: end that session first; if its page was closed, "
            f"the robot is released within {max(1, math.ceil(left_s))} s"
        )

    def _calibrate(
        self, session_id: uuid.UUID, patient: Patient, *, holder: str, user_id: uuid.UUID
    ) -> Holding:
        if self._current is not None:
            raise SessionConflictError(self._in_use_message(self._current))
        if not self._robot.available:
            raise RobotUnavailableError("the control process is not running")
        token = secrets.token_urlsafe(24)
        restarts = self._robot.link().restarts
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
        self._held_restarts = restarts
        try:
            t1 = time.monotonic()
            # A heartbeat just before (the queue is ordered): a lease that ran out while the
            # service was slow and the arm disarmed is taken again, not refused.
            self._robot.heartbeat(token)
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
        if action is not T.END:
            # As in _calibrate: renew the control lease ahead of the command (ordered queue).
            # Only a disarmed arm can have lost it without a latched fault, so this never
            # hides a lost heartbeat while armed.
            r.heartbeat(c.token)
        if action is T.RECOVER:
            cid = r.recover(c.token)
            wait((cid,), t, lambda st: not st.alarms, "the faults were not acknowledged")
            return "faults acknowledged"
        if action is T.CALIBRATE:  # again, in a session that holds the robot
            st = r.latest()
            if st is not None and st.alarms:
                cid = r.recover(c.token)
                wait((cid,), t, lambda st: not st.alarms, "the faults were not acknowledged")
                t = time.monotonic()
            cid = r.confirm_calibration(c.token)
            wait((cid,), t, lambda st: st.calibrated, "calibration was not confirmed")
            return "faults acknowledged, calibration confirmed again"
        if action is T.ARM:
            _check_armable(r.latest())
            cid = r.arm(c.token)
            wait((cid,), t, lambda st: st.armed, "the robot refused to arm")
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
                raise SessionConflictError("the session changed meanwhile (stopped or aborted?)")
            row.state = to_state
            now = utcnow()
            if to_state is S.RUNNING and row.started_at is None:
                row.started_at = now
            if action == T.CALIBRATE:
                row.needs_calibration = False
            if to_state in (S.ENDED, S.ABORTED):
                row.ended_at = now
            s.add(
                SessionEvent(
                    session_id=session_id,
                    source="service",
                    kind=action,
                    t_monotonic_s=time.monotonic(),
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

    def interrupt_locked(
        self,
        c: Holding,
        cause: Interruption,
        reason: str,
        *,
        actor: str = "system",
        actor_id: uuid.UUID | None = None,
    ) -> Outcome:
        """Stop or abort the session for ``cause`` (:data:`STOP_OR_ABORT`; the caller holds
        :attr:`lock`); returns which."""
        outcome = STOP_OR_ABORT[cause]
        if outcome is Outcome.ABORT:
            self.abort_locked(c, reason, actor=actor, actor_id=actor_id)
        else:
            self.stop_locked(c, reason, actor=actor, actor_id=actor_id)
        return outcome

    def stop_locked(
        self,
        c: Holding,
        reason: str,
        *,
        actor: str = "system",
        actor_id: uuid.UUID | None = None,
    ) -> None:
        """Motion ended (the arm is safe): the session goes to ``stopped`` and keeps the robot,
        its lease and its recording (the caller holds :attr:`lock`). The open exercise run
        closes; the stop is an event with its monotonic time, so the stretch without motion
        shows in the recording between it and the resume. Whether calibration holds follows
        :data:`REVOKES_CALIBRATION` and the control process's own flag."""
        if self._current is not c or c.state not in ACTIVE or c.state is S.STOPPED:
            return
        from_state = c.state
        t_stop_s = time.monotonic()
        run_id = self._runs.take(c.run)
        st = self._robot.latest()
        if run_id is not None:
            note_status(c.run, st)
        codes = set() if st is None else {a.code for a in st.alarms}
        needs_calibration = bool(codes & REVOKES_CALIBRATION) or (
            st is not None and not st.calibrated
        )
        with self._db.writer() as s:
            if run_id is not None:
                end_run(s, run_id, f"session stopped: {reason}", c.run.exercise_status)
            row = s.get(TherapySession, c.session_id)
            if row is None or row.state not in ACTIVE:
                return
            row.state = S.STOPPED
            row.stop_reason = reason[:500]
            row.stops = (row.stops or 0) + 1
            row.needs_calibration = needs_calibration
            then = (
                "calibrate again (the fault may have moved the joints' zero), then arm"
                if needs_calibration
                else "acknowledge the alarm, then arm"
            )
            s.add(
                SessionEvent(
                    session_id=c.session_id,
                    source="service",
                    kind="stopped",
                    t_monotonic_s=t_stop_s,
                    message=f"{from_state} → stopped: {reason}; {then} to continue",
                )
            )
            audit.record(
                s,
                actor_id=actor_id,
                actor=actor,
                action="session.stop",
                patient_id=row.patient_id,
                target=f"session {c.session_id}",
                from_value={"state": str(from_state)},
                to_value={"state": str(S.STOPPED), "reason": reason[:200]},
            )
        c.state = S.STOPPED
        c.needs_calibration = needs_calibration
        _log.warning("session %s stopped: %s", c.session_id, reason)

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
        """Stop controlling: flush the recording, stop heartbeating and give the lease back
        (the next session takes the robot at once, not after the control process's own
        heartbeat watchdog)."""
        if self._current is not c:
            return
        self._recorder.finish(c.session_id, c.recording)
        if self._robot.simulated:
            with Quiet():  # the virtual patient's hand lets go with the session
                self._robot.set_external_force(c.token, (0.0, 0.0))
        with Quiet():
            self._robot.release(c.token)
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

    def control_lost(self, link: RobotLink) -> None:
        """The control process ended unexpectedly (called by its supervision at once, and by
        the pump as a back-stop): abort the session that held the robot, naming the cause."""
        if not self.lock.acquire(timeout=_LOST_LOCK_S):
            _log.error("control process lost: the session lock is busy; the pump aborts")
            return
        try:
            c = self._current
            if c is not None:
                self.interrupt_locked(c, Interruption.CONTROL_PROCESS_LOST, lost_reason(link))
        finally:
            self.lock.release()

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
        link = self._robot.link()
        if link.degraded or link.restarts != self._held_restarts:
            # (restarts: its process was replaced before the supervision's abort got through)
            self.control_lost(link)
            return
        now = time.monotonic()
        if c.lease_lost(now):
            with self.lock:
                if self._current is c:
                    with Quiet():
                        self._robot.disarm(c.token)
                    self.interrupt_locked(
                        c,
                        Interruption.LEASE_LOST,
                        "control lease lost: no heartbeat from the controlling client for "
                        f"{self._settings.lease_timeout_s:.1f} s; the arm went to the safe state",
                    )
            return
        if c.heartbeat_due(self._settings.control_heartbeat_period_s, now):
            with Quiet():
                self._robot.heartbeat(c.token)
            c.last_heartbeat_s = now
        if c.state in ARMED_STATES or c.state is S.STOPPED:
            self._watch(c)

    def _watch(self, c: Holding) -> None:
        """Stop or abort the session when the arm left the armed state under it (armed
        states), or when the control process is gone (armed and stopped)."""
        st = self._robot.latest()
        if c.state in ARMED_STATES:
            self._runs.track(c.run, st)
        problem: tuple[Interruption, str] | None = None
        if not self._robot.available:
            return  # it ended: the supervision aborts the session, naming the cause
        if c.state is S.STOPPED:
            return
        if st is not None and st.alarms:
            cause = interruption_of({a.code for a in st.alarms})
            sent = self.estop_sent_s
            if cause is Interruption.ESTOP and sent is not None and time.monotonic() < sent + 2.0:
                return  # the e-stop's request stops the session, naming who pressed it
            problem = (cause, alarm_words(st.alarms))
        elif st is not None and not st.armed:
            problem = (Interruption.SAFE_STATE, "the control process disarmed (safe state)")
        if problem and self.lock.acquire(blocking=False):
            try:
                watched = ARMED_STATES | {S.STOPPED}
                if self._current is c and c.state in watched:
                    self.interrupt_locked(c, *problem)
            finally:
                self.lock.release()


def _check_armable(st: RobotState | None) -> None:
    """Refuse to arm while the device e-stop is asserted or faults are latched.

    Raises:
        SessionConflictError: what to do first, in words.
    """
    if st is None:
        return
    if st.device_estop.asserted:
        raise SessionConflictError(
            "the device e-stop is pressed — release it first"
            if st.device_estop is DeviceEStopState.PRESSED
            else "the device e-stop cannot be read — check its wiring, then release it"
        )
    if st.alarms:
        raise SessionConflictError(
            "the motors cannot be armed while an alarm is active ("
            + "; ".join(a.message for a in st.alarms)
            + "): acknowledge the alarms first"
        )
