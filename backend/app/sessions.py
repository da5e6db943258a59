"""Therapy sessions on the robot: state machine, control lease, heartbeats, recordings (layer:
backend app).

States: created → calibrated → armed → running ⇄ paused → ended; any active state → aborted on
a fault, an e-stop, or the loss of the control lease. Illegal transitions are
:class:`SessionConflictError` (409). One session at a time holds the robot: from *calibrate* on, the
client (the therapist's login or token) that calibrated holds the **control lease**, renewed by
``POST /sessions/{id}/heartbeat``; the service then sends the control process a heartbeat every
``control_heartbeat_period_s``. When the lease runs out the service stops heartbeating and
disarms, so the control process goes to its safe state even if the service itself hangs.

The pump thread also drains the control process's events (persisted as session events) and
black-box batches (chunked per ``chunk_period_s``, compressed, written by the writer thread:
one writer, in order).

Exercises run only in a running session, started and stopped by the lease holder. Each is an
``ExerciseRun`` row, written once the control process accepted it; the row closes (ended_at,
end_reason, the assistance level and trial counts) when the therapist stops it, when the
control process reports it finished or stopped, or when the session pauses, ends or aborts.
The control process's exercise events (trials, every assistance adaptation) are session events
like all others. When a session ends or aborts its outcome measures are computed from the
recording and stored (the outcomes thread), so the patient's history reads them at once.
"""

from __future__ import annotations

import collections
import logging
import math
import queue
import secrets
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.app import audit
from backend.app.db import Database
from backend.app.db.models import (
    ExerciseRun,
    Patient,
    Prescription,
    PrescriptionStatus,
    RecordingChunk,
    SessionEvent,
    SessionState,
    TherapySession,
    utcnow,
)
from backend.app.exercise_runs import describe, spec_to_json, virtual_patient_to_json
from backend.app.recording import CODEC_ID, Chunker, encode_chunk
from backend.app.robot import (
    RobotEvent,
    RobotLimits,
    RobotPort,
    RobotPrescription,
    RobotState,
    RobotUnavailableError,
)
from backend.app.settings import Settings
from backend.exercises import ExerciseSpec, VirtualPatientParams

if TYPE_CHECKING:
    from backend.control.messages import ExerciseStatus

__all__ = ["ACTIONS", "SessionConflictError", "SessionManager"]

_log = logging.getLogger(__name__)

S = SessionState
ACTIVE = frozenset({S.CALIBRATED, S.ARMED, S.RUNNING, S.PAUSED})
ARMED_STATES = frozenset({S.ARMED, S.RUNNING, S.PAUSED})
ACTIONS: dict[str, tuple[frozenset[SessionState], SessionState]] = {
    "calibrate": (frozenset({S.CREATED}), S.CALIBRATED),
    "recover": (frozenset({S.CALIBRATED}), S.CALIBRATED),
    "arm": (frozenset({S.CALIBRATED}), S.ARMED),
    "start": (frozenset({S.ARMED}), S.RUNNING),
    "pause": (frozenset({S.RUNNING}), S.PAUSED),
    "resume": (frozenset({S.PAUSED}), S.RUNNING),
    "end": (frozenset({S.CREATED}) | ACTIVE, S.ENDED),
}
"""Every transition: the states it is allowed from, and the state it leads to."""

_WAIT_S = 3.0
_EXERCISE_WAIT_S = 2.0
"""How long the control process may take to confirm an exercise's start or stop."""
_EXERCISE_GRACE_S = 1.0
"""An open exercise run whose exercise the snapshots no longer show for this long is closed."""
_ENDS_EXERCISE = {"pause": "paused", "end": "ended"}
"""Transitions that end the running exercise, and how its end reason says it."""


class SessionConflictError(Exception):
    """The transition is not allowed now (409)."""


@dataclass
class _Control:
    session_id: uuid.UUID
    patient_id: uuid.UUID
    token: str
    holder: str
    holder_user: uuid.UUID
    lease_expires_s: float
    state: SessionState
    chunker: Chunker
    therapist_id: uuid.UUID | None = None
    """The patient's therapist (who may see the session besides admins and researchers)."""
    last_heartbeat_s: float = 0.0
    samples: int = 0
    chunks: int = 0
    dropped_gaps: int = 0
    last_cycle: int | None = None
    prescription_id: uuid.UUID | None = None
    exercise_id: uuid.UUID | None = None
    """The open exercise run (None: none is running)."""
    exercise_t0_s: float = 0.0
    exercise_status: ExerciseStatus | None = None
    """The latest status the control process reported of the open run."""
    exercise_status_t_s: float = -math.inf
    """The snapshot time of ``exercise_status`` (an older snapshot never replaces it)."""
    exercise_end: tuple[str, float] | None = None
    """The control process reported the open run's end: (its message, when), not yet closed."""


@dataclass(frozen=True)
class ControlView:
    """A read-only view of the session that holds the robot."""

    session_id: uuid.UUID
    state: SessionState
    holder_user: uuid.UUID
    lease_remaining_s: float
    prescription_id: uuid.UUID | None = None
    """The session's current prescription version (changes with :meth:`change_prescription`)."""
    therapist_id: uuid.UUID | None = None
    """The patient's therapist."""


@dataclass
class _Writes:
    q: queue.Queue[Callable[[Session], None] | None] = field(default_factory=queue.Queue)
    done: int = 0


class SessionManager:
    """Owns the robot's control lease and the recording of the session that holds it."""

    def __init__(self, settings: Settings, db: Database, robot: RobotPort) -> None:
        self._settings = settings
        self._db = db
        self._robot = robot
        self._ctl_lock = threading.RLock()
        self._control: _Control | None = None
        self._last_holder: uuid.UUID | None = None
        self._recent: collections.deque[RobotEvent] = collections.deque(maxlen=500)
        self._recent_lock = threading.Lock()
        self._bb_lock = threading.Lock()
        self._stop = threading.Event()
        self._writes = _Writes()
        self._pump_thread: threading.Thread | None = None
        self._writer_thread: threading.Thread | None = None
        self._exercise_lock = threading.Lock()
        self._outcomes: queue.Queue[uuid.UUID | threading.Event | None] = queue.Queue()
        self._outcomes_thread: threading.Thread | None = None
        self.pump_period_s = min(0.05, settings.control_heartbeat_period_s)

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        self._close_stale_exercises()
        self._writer_thread = threading.Thread(target=self._writer, name="db-writer", daemon=True)
        self._writer_thread.start()
        self._pump_thread = threading.Thread(target=self._pump, name="session-pump", daemon=True)
        self._pump_thread.start()
        self._outcomes_thread = threading.Thread(
            target=self._outcomes_worker, name="session-outcomes", daemon=True
        )
        self._outcomes_thread.start()

    def stop(self) -> None:
        """Disarm and close the active session (aborted: the service stopped), then stop."""
        with self._ctl_lock:
            c = self._control
            if c is not None:
                with _Quiet():
                    self._robot.disarm(c.token)
                self._abort_locked(c, "the service stopped during the session", interrupted=True)
        self._stop.set()
        if self._pump_thread is not None:
            self._pump_thread.join(5)
        self._outcomes.put(None)
        if self._outcomes_thread is not None:
            self._outcomes_thread.join(30)
        self._writes.q.put(None)
        if self._writer_thread is not None:
            self._writer_thread.join(10)

    def _close_stale_exercises(self) -> None:
        """Exercise runs left open by a previous run of the service (a crash) are closed: no
        session holds the robot at start-up."""
        with self._db.writer() as s:
            stale = s.scalars(select(ExerciseRun).where(ExerciseRun.ended_at.is_(None))).all()
            for run in stale:
                self._end_run(
                    s, run.id, "interrupted: the service stopped during the exercise", None
                )
        if stale:
            _log.warning("closed %d exercise run(s) left open by a previous run", len(stale))

    # ------------------------------------------------------------------ queries

    def control(self) -> ControlView | None:
        c = self._control
        if c is None:
            return None
        return ControlView(
            c.session_id,
            c.state,
            c.holder_user,
            max(0.0, c.lease_expires_s - time.monotonic()),
            c.prescription_id,
            c.therapist_id,
        )

    def holds_lease(self, holder: str) -> bool:
        """Whether the client ``holder`` (a principal's credential id) holds the control lease
        of the session that holds the robot now (cheap, thread-safe, no database)."""
        c = self._control
        return c is not None and c.holder == holder and time.monotonic() <= c.lease_expires_s

    def last_holder(self) -> uuid.UUID | None:
        """The session that held the robot most recently, while no session holds it (its page
        keeps seeing the arm's state, e.g. the safe state after its e-stop); else None."""
        return None if self._control is not None else self._last_holder

    def flush_writes(self, timeout_s: float = 5.0) -> None:
        """Wait until every queued write is done (tests, exports)."""
        done = threading.Event()
        self._writes.q.put(lambda _s: done.set())
        done.wait(timeout_s)

    # ------------------------------------------------------------------ transitions

    def transition(
        self, session_id: uuid.UUID, action: str, *, holder: str, user_id: uuid.UUID, actor: str
    ) -> SessionState:
        """Run ``action`` on the session (access already checked by the caller).

        Raises:
            SessionConflictError: illegal now (the message says why); nothing was changed.
            RobotUnavailableError: no control process.
        """
        allowed, target = ACTIONS[action]
        with self._ctl_lock:
            with self._db.reader() as s:
                row = s.get(TherapySession, session_id)
                if row is None:
                    raise SessionConflictError("the session no longer exists")
                state = row.state
                patient = s.get(Patient, row.patient_id)
                rx = s.get(Prescription, row.prescription_id)
            if state not in allowed:
                raise SessionConflictError(
                    f"cannot {action} a session that is {state} (allowed from: "
                    + ", ".join(sorted(str(a) for a in allowed))
                    + ")"
                )
            c = self._control
            note = ""
            if action == "calibrate":
                assert patient is not None
                c = self._calibrate(session_id, patient, holder=holder, user_id=user_id)
                c.prescription_id = None if rx is None else rx.id
            elif action == "end" and state is S.CREATED:
                c = None
            else:
                c = self._holder_control(session_id, holder)
                # taken first: the control process's own "exercise stopped" event must not
                # close the run with its reason before the session's is written
                run_id = self._take_exercise(c) if action in _ENDS_EXERCISE else None
                if run_id is not None:
                    self._note_exercise_status(c, self._robot.latest())
                try:
                    note = self._act(c, action, rx)
                except BaseException:
                    self._restore_exercise(c, run_id)
                    raise
                if run_id is not None:
                    self._write_exercise_end(
                        run_id, f"session {_ENDS_EXERCISE[action]} by {actor}", c.exercise_status
                    )
            self._commit(session_id, state, target, actor, user_id, action, note)
            if c is not None:
                c.state = target
                if target is S.ENDED:
                    self._release_locked(c)
        if target is S.ENDED:
            # The session's last chunk is written before "end" answers: a download started
            # right after it has the whole recording.
            self.flush_writes()
            self._outcomes.put(session_id)
        return target

    def heartbeat(self, session_id: uuid.UUID, *, holder: str) -> float:
        """Renew the lease; returns the seconds it now runs.

        Raises:
            SessionConflictError: this client does not hold the session's lease.
        """
        with self._ctl_lock:
            c = self._holder_control(session_id, holder)
            c.lease_expires_s = time.monotonic() + self._settings.lease_timeout_s
            return self._settings.lease_timeout_s

    # ------------------------------------------------------------------ exercises

    def start_exercise(
        self,
        session_id: uuid.UUID,
        *,
        holder: str,
        user_id: uuid.UUID,
        actor: str,
        spec: ExerciseSpec,
        geometry: dict[str, Any],
        virtual_patient: VirtualPatientParams | None,
    ) -> ExerciseRun:
        """Run an exercise (already validated by the caller) in the running session.

        Written (the run, a session event, the audit entry) only once the control process
        confirmed the start.

        Raises:
            SessionConflictError: the session is not running, another client holds its lease,
                an exercise is running, or the control process refused it (its reason);
                nothing was written.
            RobotUnavailableError: no control process.
        """
        with self._ctl_lock:
            state, patient_id = self._state_of(session_id)
            if state is not S.RUNNING:
                raise SessionConflictError(
                    f"the session is {state}: an exercise needs a running session (start or "
                    "resume it first)"
                )
            c = self._holder_control(session_id, holder)
            st = self._robot.latest()
            # A finished exercise (holding its last target) or the glide back after a stop
            # may be replaced: the control process ramps from its live law into the new one.
            unfinished = st is not None and st.exercise is not None and not st.exercise.finished
            if c.exercise_id is not None or unfinished:
                raise SessionConflictError("an exercise is already running: stop it first")
            if st is not None and not st.mode.startswith("stiffness"):
                raise SessionConflictError(
                    f"the arm is in {st.mode}, not in the session's stiffness prescription (an "
                    "exercise ended into HOLD): pause and resume the session first"
                )
            t = time.monotonic()
            self._robot.start_exercise(c.token, spec, virtual_patient)
            try:
                self._await_exercise_start(t, spec)
            except SessionConflictError:
                with _Quiet():  # it may still start late: never leave it running unrecorded
                    self._robot.stop_exercise(c.token)
                raise
            run = ExerciseRun(
                session_id=session_id,
                spec=spec_to_json(spec),
                geometry=geometry,
                virtual_patient=virtual_patient_to_json(virtual_patient),
                started_by=user_id,
                t_started_monotonic_s=t,
                trials_ended=0,
                trials_succeeded=0,
            )
            try:
                self._write_exercise_start(run, state, patient_id, actor, user_id, spec)
            except BaseException:
                with _Quiet():
                    self._robot.stop_exercise(c.token)
                raise
            with self._exercise_lock:
                c.exercise_id, c.exercise_t0_s, c.exercise_status = run.id, t, None
                c.exercise_status_t_s = t  # a snapshot from before the start is not its status
                c.exercise_end = None
            _log.info("session %s: exercise %s started (%s)", session_id, run.id, describe(spec))
            return run

    def stop_exercise(
        self, session_id: uuid.UUID, *, holder: str, user_id: uuid.UUID, actor: str
    ) -> ExerciseRun:
        """End the running exercise (the arm holds where it is); returns its closed run.

        Raises:
            SessionConflictError: this client does not hold the session's lease, or no
                exercise is running.
            RobotUnavailableError: no control process (the run stays open).
        """
        with self._ctl_lock:
            c = self._holder_control(session_id, holder)
            st = self._robot.latest()
            self._note_exercise_status(c, st)
            live = st is not None and st.exercise is not None
            if c.exercise_id is None and not live:
                raise SessionConflictError("no exercise is running in this session")
            t = time.monotonic()
            run_id = self._take_exercise(c)  # before the control process's stop event
            try:
                self._robot.stop_exercise(c.token)
            except BaseException:
                self._restore_exercise(c, run_id)
                raise
            self._await_exercise_stop(c, t)
            if run_id is not None:
                self._write_exercise_end(
                    run_id, f"stopped by {actor}", c.exercise_status, actor=actor, user_id=user_id
                )
            with self._db.reader() as s:
                run = (
                    s.get(ExerciseRun, run_id)
                    if run_id is not None
                    else s.scalars(
                        select(ExerciseRun)
                        .where(ExerciseRun.session_id == session_id)
                        .order_by(ExerciseRun.started_at.desc())
                        .limit(1)
                    ).first()
                )
            if run is None:
                raise SessionConflictError("no exercise is running in this session")
            return run

    def exercise_live(self, session_id: uuid.UUID) -> tuple[uuid.UUID | None, Any]:
        """The open run of the session that holds the robot and the control process's status
        of it (``ExerciseStatus``), or (None, None)."""
        c = self._control
        if c is None or c.session_id != session_id or c.exercise_id is None:
            return None, None
        st = self._robot.latest()
        return c.exercise_id, None if st is None else st.exercise

    def _state_of(self, session_id: uuid.UUID) -> tuple[SessionState, uuid.UUID]:
        with self._db.reader() as s:
            row = s.get(TherapySession, session_id)
            if row is None:
                raise SessionConflictError("the session no longer exists")
            return row.state, row.patient_id

    def _await_exercise_start(self, t_sent: float, spec: ExerciseSpec) -> None:
        """Wait for the control process to confirm the start (an EXERCISE "started" event or
        a snapshot running this spec); its refusal is the conflict's reason."""
        deadline = t_sent + _EXERCISE_WAIT_S
        confirmed = False
        while time.monotonic() < deadline:
            for e in self._events_since(t_sent):
                if e.kind == "command_rejected" and e.message.startswith("StartExercise"):
                    raise SessionConflictError(
                        f"the control process refused the exercise: {e.message}"
                    )
                if e.kind == "fault":
                    raise SessionConflictError(f"the exercise did not start: fault {e.message}")
                started = e.kind == "exercise" and e.message.startswith("exercise started")
                if started and not confirmed:  # the snapshot follows within a few cycles
                    confirmed, deadline = True, min(deadline, time.monotonic() + 0.5)
            st = self._robot.latest()
            ex = None if st is None else st.exercise
            if (
                st is not None
                and ex is not None
                and st.t_monotonic_s > t_sent
                and ex.spec == spec
                and not ex.finished
                and ex.elapsed_s <= st.t_monotonic_s - t_sent + 0.05
            ):
                return
            time.sleep(0.01)
        if confirmed:
            return
        raise SessionConflictError(
            f"the control process did not confirm the exercise in {_EXERCISE_WAIT_S:.0f} s"
        )

    def _await_exercise_stop(self, c: _Control, t_sent: float) -> None:
        """Wait (best effort) until the control process no longer runs an exercise, keeping
        its last status (a trial may end between the request and the stop)."""
        deadline = t_sent + _EXERCISE_WAIT_S
        t_end_s = t_sent  # the stop event's time, once seen
        while time.monotonic() < deadline:
            st = self._robot.latest()
            self._note_exercise_status(c, st)
            for e in self._events_since(t_sent):
                if e.kind == "exercise" and e.message.startswith(
                    ("exercise stopped", "exercise finished")
                ):
                    t_end_s = max(t_end_s, e.t_monotonic_s)
                if e.kind == "command_rejected" and e.message.startswith("StopExercise"):
                    _log.info("StopExercise answered: %s", e.message)
                    return
            # Done when a snapshot from after the stop (and after its event: snapshots and
            # events come on separate channels) no longer shows the exercise; the next request
            # then sees it gone.
            if st is not None and st.t_monotonic_s > t_end_s and st.exercise is None:
                return
            time.sleep(0.01)
        _log.warning("the control process did not confirm the exercise's stop")

    def _take_exercise(self, c: _Control) -> uuid.UUID | None:
        """The open run's id, which the caller then closes (exactly one caller gets it)."""
        with self._exercise_lock:
            run_id, c.exercise_id = c.exercise_id, None
            return run_id

    def _restore_exercise(self, c: _Control, run_id: uuid.UUID | None) -> None:
        """Give back a run taken by :meth:`_take_exercise` whose end did not happen."""
        if run_id is not None:
            with self._exercise_lock:
                if c.exercise_id is None:
                    c.exercise_id = run_id

    def _write_exercise_start(
        self,
        run: ExerciseRun,
        state: SessionState,
        patient_id: uuid.UUID,
        actor: str,
        user_id: uuid.UUID,
        spec: ExerciseSpec,
    ) -> None:
        vp = run.virtual_patient is not None
        with self._db.writer() as s:
            row = s.get(TherapySession, run.session_id)
            if row is None or row.state is not state:
                raise SessionConflictError("the session changed meanwhile (aborted?)")
            s.add(run)
            s.flush()
            s.add(
                SessionEvent(
                    session_id=run.session_id,
                    source="service",
                    kind="exercise",
                    message=f"exercise started by {actor}: {describe(spec)}"
                    + (" (virtual patient)" if vp else ""),
                )
            )
            audit.record(
                s,
                actor_id=user_id,
                actor=actor,
                action="exercise.start",
                patient_id=patient_id,
                target=f"exercise {run.id}",
                to_value={
                    "session": str(run.session_id),
                    "kind": spec.kind.value,
                    "mode": spec.mode.value,
                    "virtual_patient": vp,
                },
            )

    def _write_exercise_end(
        self,
        run_id: uuid.UUID,
        reason: str,
        status: ExerciseStatus | None,
        *,
        actor: str | None = None,
        user_id: uuid.UUID | None = None,
    ) -> None:
        """Close the run now (in the caller's thread)."""
        with self._db.writer() as s:
            self._end_run(s, run_id, reason, status, actor=actor, user_id=user_id)

    def _end_run(
        self,
        s: Session,
        run_id: uuid.UUID,
        reason: str,
        status: ExerciseStatus | None,
        *,
        actor: str | None = None,
        user_id: uuid.UUID | None = None,
    ) -> None:
        run = s.get(ExerciseRun, run_id)
        if run is None or run.ended_at is not None:
            return
        run.ended_at = utcnow()
        run.end_reason = reason[:500]
        if status is not None:
            run.mean_k_scale = float(status.mean_k_scale)
            run.trials_ended = int(status.trials_ended)
            run.trials_succeeded = int(status.trials_succeeded)
        s.add(
            SessionEvent(
                session_id=run.session_id,
                source="service",
                kind="exercise",
                message=f"exercise ended: {reason} ({run.trials_succeeded} of "
                f"{run.trials_ended} trials succeeded)",
            )
        )
        if actor is not None:
            row = s.get(TherapySession, run.session_id)
            audit.record(
                s,
                actor_id=user_id,
                actor=actor,
                action="exercise.stop",
                patient_id=None if row is None else row.patient_id,
                target=f"exercise {run.id}",
                to_value={"session": str(run.session_id), "reason": reason[:200]},
            )

    def _exercise_ended_by_control(self, c: _Control, reason: str) -> None:
        """Close the open run (in the writer thread) with the latest status."""
        run_id = self._take_exercise(c)
        c.exercise_end = None
        if run_id is None:
            return
        status = c.exercise_status
        self._writes.q.put(lambda s: self._end_run(s, run_id, reason, status))

    @staticmethod
    def _note_exercise_status(c: _Control, st: RobotState | None) -> None:
        """Keep the exercise status of ``st`` when it has one and is the newest seen (the
        pump and a request both read snapshots; the counts a run is closed with must be the
        last ones, not the pump's last look)."""
        if st is None or st.exercise is None or st.t_monotonic_s < c.exercise_status_t_s:
            return
        c.exercise_status, c.exercise_status_t_s = st.exercise, st.t_monotonic_s

    def _track_exercise(self, c: _Control, st: RobotState | None) -> None:
        """Keep the open run's latest status; close it once the control process reported its
        end (as soon as a snapshot at least as new as the event gives the final counts) or no
        longer runs it (a missed end event)."""
        if c.exercise_id is None or st is None:
            return
        self._note_exercise_status(c, st)
        end = c.exercise_end
        if end is not None:
            reason, t_event_s = end
            if st.t_monotonic_s >= t_event_s or time.monotonic() > t_event_s + _EXERCISE_GRACE_S:
                self._exercise_ended_by_control(c, reason)
        elif st.exercise is None and st.t_monotonic_s > c.exercise_t0_s + _EXERCISE_GRACE_S:
            self._exercise_ended_by_control(c, "ended by the control process")

    def _outcomes_worker(self) -> None:
        from backend.app.outcome_measures import store_outcome

        while True:
            item = self._outcomes.get()
            if item is None:
                return
            if isinstance(item, threading.Event):
                item.set()
                continue
            try:
                self.flush_writes(30.0)
                store_outcome(self._db, item)
            except Exception:
                _log.exception("session %s: outcome measures could not be stored", item)

    def flush_outcomes(self, timeout_s: float = 30.0) -> None:
        """Wait until every queued outcome computation is done (tests)."""
        done = threading.Event()
        self._outcomes.put(done)
        done.wait(timeout_s)

    def external_force(
        self, session_id: uuid.UUID, *, holder: str, f_n: tuple[float, float]
    ) -> None:
        """Simulated arm: the virtual patient's hand pushes the endpoint (N, base frame)."""
        with self._ctl_lock:
            c = self._holder_control(session_id, holder)
            self._robot.set_external_force(c.token, f_n)

    def change_prescription(
        self,
        session_id: uuid.UUID,
        *,
        holder: str,
        user_id: uuid.UUID,
        actor: str,
        request: dict[str, Any],
        result: dict[str, Any],
    ) -> Prescription:
        """Make a new, feasible prescription version the patient's active one and the session's.

        ``request`` / ``result`` are the mapper's request and its result under the patient's
        caps (JSON, as stored). A session that holds the robot may only be changed by the
        client holding its lease; while it is running, the control process gets the new
        prescription first (it ramps to it) and the version is written only once it accepted
        it. While armed (HOLD) or paused the arm keeps holding: the next ``start`` / ``resume``
        renders the new version (no motion without the therapist's explicit action).

        Raises:
            SessionConflictError: the session ended, another client holds its lease, or the
                control process refused the prescription; nothing was written.
            RobotUnavailableError: no control process.
        """
        with self._ctl_lock:
            with self._db.reader() as s:
                row = s.get(TherapySession, session_id)
                if row is None:
                    raise SessionConflictError("the session no longer exists")
                state, patient_id = row.state, row.patient_id
            if state in (S.ENDED, S.ABORTED):
                raise SessionConflictError(f"the session is {state}: its prescription is final")
            c = self._holder_control(session_id, holder) if state in ACTIVE else None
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
                self._robot.set_prescription(c.token, robot_prescription(new))
                self._await_event(t, "prescription", "the control process refused the prescription")
            try:
                previous = self._write_prescription(
                    session_id, new, state=state, actor=actor, user_id=user_id, sent=sent
                )
            except BaseException:
                if c is not None and sent:
                    self._restore_prescription(c)
                raise
            if c is not None:
                c.prescription_id = new.id
            _log.info("session %s: prescription v%s -> v%s", session_id, previous, new.version)
            return new

    def _write_prescription(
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

    def _restore_prescription(self, c: _Control) -> None:
        """Best effort after a failed write: render the session's stored version again."""
        try:
            with self._db.reader() as s:
                row = s.get(TherapySession, c.session_id)
                rx = None if row is None else s.get(Prescription, row.prescription_id)
            if rx is not None:
                self._robot.set_prescription(c.token, robot_prescription(rx))
        except Exception:
            _log.exception("could not restore the stored prescription of session %s", c.session_id)

    def estop_now(self, *, actor: str) -> float:
        """Send the software e-stop and return at once (no lock, no database, no wait: the
        routes call it on the event loop before anything else, so a busy service does not
        delay it; the control process acts at its next cycle start). Returns when it was sent
        (monotonic s).

        Raises:
            RobotUnavailableError: no control process (the hardware e-stop still works).
        """
        c = self._control
        t_sent = time.monotonic()
        self._robot.estop(c.token if c else "", f"service: {actor}")
        return t_sent

    def estop(
        self,
        session_id: uuid.UUID | None,
        *,
        actor: str,
        user_id: uuid.UUID,
        sent_at_s: float | None = None,
    ) -> bool:
        """Software e-stop from anyone allowed to see the session: the control process goes
        safe within a cycle; an active session is aborted. Returns whether one was aborted.
        ``sent_at_s``: :meth:`estop_now` already sent it then; this does the rest.

        Raises:
            RobotUnavailableError: no control process (the hardware e-stop still works).
        """
        if sent_at_s is None:
            sent_at_s = self.estop_now(actor=actor)
        self._wait_until_disarmed(sent_at_s, timeout_s=0.5)
        with self._ctl_lock:
            c = self._control
            if c is not None and (session_id is None or c.session_id == session_id):
                self._abort_locked(c, f"e-stop by {actor}", actor=actor, actor_id=user_id)
                return True
        return False

    def _wait_until_disarmed(self, t_sent_s: float, *, timeout_s: float) -> None:
        """Give the control process a moment to report the safe state and its e-stop event
        (they come on separate channels), so that the event still belongs to the session
        before it is aborted and the e-stop's answer reflects the arm's real state."""
        deadline = time.monotonic() + timeout_s
        st = self._robot.latest()
        # An e-stop latched before this one was sent gets no second event (one per fault).
        latched_before = (
            st is not None
            and st.t_monotonic_s < t_sent_s
            and any(a.code == "estop" for a in st.alarms)
        )
        while time.monotonic() < deadline:
            st = self._robot.latest()
            if st is None or not self._robot.available:
                return
            if not st.armed and (
                latched_before
                or any(
                    e.kind == "fault" and "e-stop" in e.message
                    for e in self._events_since(t_sent_s)
                )
            ):
                return
            time.sleep(0.01)
        _log.error(
            "the control process did not report the e-stop within %.1f s (armed: %s)",
            timeout_s,
            None if (st := self._robot.latest()) is None else st.armed,
        )

    # ------------------------------------------------------------------ robot actions

    def _holder_control(self, session_id: uuid.UUID, holder: str) -> _Control:
        c = self._control
        if c is None or c.session_id != session_id:
            raise SessionConflictError("this session does not hold the robot (calibrate it first)")
        if c.holder != holder:
            raise SessionConflictError(
                "another client holds the control lease of this session; only the client that "
                "calibrated it may control it"
            )
        return c

    def _calibrate(
        self, session_id: uuid.UUID, patient: Patient, *, holder: str, user_id: uuid.UUID
    ) -> _Control:
        if self._control is not None:
            raise SessionConflictError(
                f"the robot is in use by session {self._control.session_id}: end it first"
            )
        if not self._robot.available:
            raise RobotUnavailableError("the control process is not running")
        token = secrets.token_urlsafe(24)
        t_sent = time.monotonic()
        deadline = t_sent + _WAIT_S
        while True:  # a previous session's lease may still be running out (< 1 s)
            self._robot.heartbeat(token)
            time.sleep(self.pump_period_s)
            if any(e.kind == "lease_acquired" for e in self._events_since(t_sent)):
                break
            if time.monotonic() > deadline:
                raise SessionConflictError("the control process did not grant the control lease")
        limits = RobotLimits(
            force_max_n=patient.force_max_n,
            q_min_rad=None if patient.q_min_rad is None else _pair(patient.q_min_rad),
            q_max_rad=None if patient.q_max_rad is None else _pair(patient.q_max_rad),
        )
        c = _Control(
            session_id=session_id,
            patient_id=patient.id,
            token=token,
            holder=holder,
            holder_user=user_id,
            lease_expires_s=time.monotonic() + self._settings.lease_timeout_s,
            state=S.CREATED,
            chunker=Chunker(self._settings.chunk_period_s),
            therapist_id=patient.therapist_id,
        )
        self._control = c
        try:
            t1 = time.monotonic()
            self._robot.set_limits(token, limits)
            self._robot.confirm_calibration(token)
            self._await(t1, lambda st: st.calibrated, "calibration was not confirmed")
        except BaseException:
            self._control = None
            raise
        return c

    def _act(self, c: _Control, action: str, rx: Prescription | None) -> str:
        t = time.monotonic()
        r = self._robot
        if action == "recover":
            r.recover(c.token)
            self._await(t, lambda st: not st.alarms, "the faults were not acknowledged")
            return "faults acknowledged"
        if action == "arm":
            st = r.latest()
            if st is not None and st.alarms:
                raise SessionConflictError(
                    "faults are latched: "
                    + "; ".join(f"{a.code}: {a.message}" for a in st.alarms)
                    + " — acknowledge them first (POST /api/sessions/{id}/recover)"
                )
            r.arm(c.token)
            self._await(t, lambda st: st.armed, "the control process refused to arm")
            return "armed"
        if action in ("start", "resume"):
            assert rx is not None
            r.set_prescription(c.token, robot_prescription(rx))
            self._await(
                t, lambda st: st.mode.startswith("stiffness"), "the prescription was refused"
            )
            return f"prescription v{rx.version} ({rx.request['method']})"
        if action == "pause":
            r.hold(c.token)
            self._await(t, lambda st: st.mode == "hold", "the control process did not pause")
            return "holding the current pose"
        if action == "end":
            with _Quiet():
                r.disarm(c.token)
            return "disarmed"
        raise ValueError(action)

    def _await(self, t_sent: float, ok: Callable[[RobotState], bool], what: str) -> None:
        deadline = t_sent + _WAIT_S
        while time.monotonic() < deadline:
            st = self._robot.latest()
            if st is not None and st.t_monotonic_s > t_sent and ok(st):
                return
            rejected = [e for e in self._events_since(t_sent) if e.kind == "command_rejected"]
            if rejected:
                raise SessionConflictError(f"{what}: {rejected[-1].message}")
            faults = [e for e in self._events_since(t_sent) if e.kind == "fault"]
            if faults:
                raise SessionConflictError(f"{what}: fault {faults[-1].message}")
            time.sleep(0.01)
        raise SessionConflictError(f"{what}: no answer from the control process in {_WAIT_S:.0f} s")

    def _await_event(self, t_sent: float, kind: str, what: str) -> None:
        """Wait for the control process's ``kind`` event after ``t_sent`` (or its refusal)."""
        deadline = t_sent + _WAIT_S
        while time.monotonic() < deadline:
            events = self._events_since(t_sent)
            for e in events:
                if e.kind in ("command_rejected", "fault"):
                    raise SessionConflictError(f"{what}: {e.message}")
                if e.kind == kind:
                    return
            time.sleep(0.01)
        raise SessionConflictError(f"{what}: no answer from the control process in {_WAIT_S:.0f} s")

    def _events_since(self, t: float) -> list[RobotEvent]:
        self._drain_events()
        with self._recent_lock:
            return [e for e in self._recent if e.t_monotonic_s >= t]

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

    def _abort_locked(
        self,
        c: _Control,
        reason: str,
        *,
        interrupted: bool = False,
        actor: str = "system",
        actor_id: uuid.UUID | None = None,
    ) -> None:
        from_state = c.state
        run_id = self._take_exercise(c)
        if run_id is not None:
            self._note_exercise_status(c, self._robot.latest())
        self._release_locked(c)
        with self._db.writer() as s:
            if run_id is not None:
                self._end_run(s, run_id, f"session aborted: {reason}", c.exercise_status)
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

    def _release_locked(self, c: _Control) -> None:
        """Stop controlling: flush the recording, stop heartbeating (the lease runs out)."""
        if self._control is not c:
            return
        self._drain_blackbox(c)
        with self._bb_lock:
            self._queue_chunk(c, c.chunker.flush())
        if self._robot.simulated:
            with _Quiet():  # the virtual patient's hand lets go with the session
                self._robot.set_external_force(c.token, (0.0, 0.0))
        self._control = None
        self._last_holder = c.session_id

    def _queue_chunk(self, c: _Control, rows: NDArray[np.void]) -> None:
        if len(rows) == 0:
            return
        cycles = rows["cycle"].astype(np.int64)
        if c.last_cycle is not None and int(cycles[0]) != c.last_cycle + 1:
            c.dropped_gaps += 1
        c.last_cycle = int(cycles[-1])
        seq = c.chunks
        c.chunks += 1
        c.samples += len(rows)
        data = encode_chunk(rows)
        chunk = RecordingChunk(
            session_id=c.session_id,
            seq=seq,
            n_samples=len(rows),
            first_cycle=int(cycles[0]),
            t0_monotonic_s=float(rows["t_monotonic_s"][0]),
            codec=CODEC_ID,
            data=data,
        )
        self._writes.q.put(lambda s: s.add(chunk))

    # ------------------------------------------------------------------ threads

    def _drain_events(self) -> list[RobotEvent]:
        events = self._robot.drain_events()
        if events:
            with self._recent_lock:
                self._recent.extend(events)
            c = self._control
            if c is not None:
                sid = c.session_id
                rows = [
                    SessionEvent(
                        session_id=sid,
                        source="control",
                        kind=e.kind,
                        t_monotonic_s=e.t_monotonic_s,
                        message=e.message[:1000],
                    )
                    for e in events
                ]
                self._writes.q.put(lambda s: s.add_all(rows))
                for e in events:
                    if e.kind == "exercise" and e.message.startswith(
                        ("exercise finished", "exercise stopped")
                    ):
                        c.exercise_end = (e.message[:500], e.t_monotonic_s)
        return events

    def _drain_blackbox(self, c: _Control | None) -> None:
        with self._bb_lock:
            for batch in self._robot.drain_blackbox():
                if c is not None:
                    for chunk in c.chunker.add(batch):
                        self._queue_chunk(c, chunk)

    def _pump(self) -> None:
        period = self.pump_period_s
        next_due = time.monotonic()
        while not self._stop.is_set():
            next_due += period
            try:
                self._pump_once()
            except Exception:
                _log.exception("session pump failed (continuing)")
            delay = next_due - time.monotonic()
            if delay < -period:
                late_s = -delay
                if late_s > 0.25:
                    _log.warning("session pump ran %.0f ms late", late_s * 1e3)
                next_due = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)

    def _pump_once(self) -> None:
        self._drain_events()
        c = self._control
        self._drain_blackbox(c)
        if c is None:
            return
        now = time.monotonic()
        if now > c.lease_expires_s:
            with self._ctl_lock:
                if self._control is c:
                    with _Quiet():
                        self._robot.disarm(c.token)
                    self._abort_locked(
                        c,
                        "control lease lost: no heartbeat from the controlling client for "
                        f"{self._settings.lease_timeout_s:.1f} s; the arm went to the safe state",
                    )
            return
        if now - c.last_heartbeat_s >= self._settings.control_heartbeat_period_s * 0.9:
            with _Quiet():
                self._robot.heartbeat(c.token)
            c.last_heartbeat_s = now
        if c.state in ARMED_STATES:
            st = self._robot.latest()
            self._track_exercise(c, st)
            problem = None
            if not self._robot.available:
                problem = "the control process stopped"
            elif st is not None and st.alarms:
                problem = "fault: " + "; ".join(f"{a.code}: {a.message}" for a in st.alarms)
            elif st is not None and not st.armed:
                problem = "the control process disarmed (safe state)"
            if problem and self._ctl_lock.acquire(blocking=False):
                try:
                    if self._control is c and c.state in ARMED_STATES:
                        self._abort_locked(c, problem)
                finally:
                    self._ctl_lock.release()

    def _writer(self) -> None:
        while True:
            job = self._writes.q.get()
            if job is None:
                return
            jobs = [job]
            while len(jobs) < 64:
                try:
                    nxt = self._writes.q.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._run_jobs(jobs)
                    return
                jobs.append(nxt)
            self._run_jobs(jobs)

    def _run_jobs(self, jobs: list[Callable[[Session], None]]) -> None:
        try:
            with self._db.writer() as s:
                for j in jobs:
                    j(s)
            self._writes.done += len(jobs)
        except Exception:
            _log.exception("recording write failed; retrying the jobs one by one")
            for j in jobs:
                try:
                    with self._db.writer() as s:
                        j(s)
                except Exception:
                    _log.exception("dropped one recording write")


def robot_prescription(rx: Prescription) -> RobotPrescription:
    """What the control process renders for a stored prescription."""
    req, res = rx.request, rx.result
    k = res["target_k_n_per_m"]
    return RobotPrescription(
        q0_rad=_pair(req["q_rad"]),
        k_n_per_m=(_pair(k[0]), _pair(k[1])),
        method=str(req["method"]),
        kp_nm_per_rad=_pair(res["k_theta_nm_per_rad"]),
        kd_nms_per_rad=_pair(res["kd_nms_per_rad"]),
        d_m=_pair(req["displacement_m"]),
    )


def _pair(v: Any) -> tuple[float, float]:
    a, b = v
    return (float(a), float(b))


def recording_stats(db: Session, session_id: uuid.UUID) -> tuple[int, int]:
    """(chunks, samples) stored for a session."""
    n, total = db.execute(
        select(func.count(), func.coalesce(func.sum(RecordingChunk.n_samples), 0)).where(
            RecordingChunk.session_id == session_id
        )
    ).one()
    return int(n), int(total)


class _Quiet:
    """Best effort: a missing control process must not stop the caller going safe."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, et: type[BaseException] | None, *_: object) -> bool:
        return et is not None and issubclass(et, RobotUnavailableError)
