"""The session manager: the one object routes and the 3D view call (layer: backend app).

A thin facade over the parts of the package, each with one concern (see the package
docstring); it builds them, runs the pump thread and keeps the public methods the routes and
the viewer use.
"""

from __future__ import annotations

import datetime as dt
import logging
import threading
import time
import uuid
from typing import Any

from sqlalchemy.orm import Session

from backend.app.db import Database
from backend.app.db.models import ExerciseRun, Prescription, SessionState, utcnow
from backend.app.robot import RobotPort
from backend.app.sessions.bridge import ControlBridge
from backend.app.sessions.estop import EStops
from backend.app.sessions.exercises import Exercises
from backend.app.sessions.idle import end_created, end_idle_created
from backend.app.sessions.machine import SessionMachine
from backend.app.sessions.outcomes import OutcomesWorker
from backend.app.sessions.prescription import PrescriptionChange
from backend.app.sessions.recorder import Recorder
from backend.app.sessions.runs import ExerciseRuns
from backend.app.sessions.state import ControlView
from backend.app.sessions.writer import Writer
from backend.app.settings import Settings
from backend.exercises import ExerciseSpec, VirtualPatientParams

__all__ = ["SessionManager"]

_log = logging.getLogger(__name__)


class SessionManager:
    """Owns the robot's control lease and the recording of the session that holds it."""

    def __init__(self, settings: Settings, db: Database, robot: RobotPort) -> None:
        self.writer = Writer(db)
        self.bridge = ControlBridge(robot)
        self.recorder = Recorder(self.writer, robot.drain_blackbox)
        self.runs = ExerciseRuns(db, self.writer)
        self.outcomes = OutcomesWorker(db, self.writer)
        self.machine = SessionMachine(
            settings,
            db,
            self.bridge,
            writer=self.writer,
            recorder=self.recorder,
            runs=self.runs,
            outcomes=self.outcomes,
        )
        self.exercises = Exercises(db, self.machine, self.bridge, self.runs)
        self.prescriptions = PrescriptionChange(db, self.machine, self.bridge)
        self.estops = EStops(self.machine, self.bridge)
        self._settings = settings
        self._db = db
        self._stop = threading.Event()
        self._pump_thread: threading.Thread | None = None
        self._next_idle_check_s = 0.0

    @property
    def pump_period_s(self) -> float:
        """The pump's period (events, black box, lease), s."""
        return self.machine.pump_period_s

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        self.runs.close_stale()
        end_idle_created(
            self._db, reason="the service restarted before it was calibrated", idle_s=None
        )
        self.writer.start()
        self._pump_thread = threading.Thread(target=self._pump, name="session-pump", daemon=True)
        self._pump_thread.start()
        self.outcomes.start()

    def stop(self) -> None:
        """Disarm and close the active session (aborted: the service stopped), then stop."""
        self.machine.shutdown()
        self._stop.set()
        if self._pump_thread is not None:
            self._pump_thread.join(5)
        self.outcomes.stop(30)
        self.writer.stop(10)

    def _pump(self) -> None:
        period = self.pump_period_s
        next_due = time.monotonic()
        while not self._stop.is_set():
            next_due += period
            try:
                self.machine.tick()
                self._end_idle_created()
            except Exception:  # noqa: BLE001 - session pump thread: log and go on
                _log.exception("session pump failed (continuing)")
            delay = next_due - time.monotonic()
            if delay < -period:
                late_s = -delay
                if late_s > 0.25:
                    _log.warning("session pump ran %.0f ms late", late_s * 1e3)
                next_due = time.monotonic()
            elif delay > 0:
                self._stop.wait(delay)

    _IDLE_CHECK_PERIOD_S = 10.0

    def _end_idle_created(self) -> None:
        """Now and then, queue the end of the sessions nobody calibrated in time."""
        now = time.monotonic()
        if now < self._next_idle_check_s:
            return
        self._next_idle_check_s = now + self._IDLE_CHECK_PERIOD_S
        timeout_s = self._settings.created_session_timeout_s
        c = self.machine.current
        keep = frozenset() if c is None else frozenset({c.session_id})
        before = utcnow() - dt.timedelta(seconds=timeout_s)
        reason = f"not calibrated within {timeout_s / 60:.0f} min of its creation"

        def job(s: Session) -> None:
            end_created(s, reason=reason, created_before=before, keep=keep)

        self.writer.put(job)

    def end_created_for(
        self,
        s: Session,
        patient_id: uuid.UUID,
        *,
        new_id: uuid.UUID,
        actor: str,
        actor_id: uuid.UUID,
    ) -> list[uuid.UUID]:
        """In ``s`` (the new session's transaction): end the patient's other ``created``
        sessions, replaced by ``new_id`` (never the one being calibrated now)."""
        c = self.machine.current
        return end_created(
            s,
            reason=f"replaced by the new session {new_id}",
            patient_id=patient_id,
            keep=frozenset({new_id} if c is None else {new_id, c.session_id}),
            actor=actor,
            actor_id=actor_id,
        )

    # ------------------------------------------------------------------ queries

    def control(self) -> ControlView | None:
        return self.machine.control()

    def holds_lease(self, holder: str) -> bool:
        """Whether the client ``holder`` (a principal's credential id) holds the control lease
        of the session that holds the robot now (cheap, thread-safe, no database)."""
        return self.machine.holds_lease(holder)

    def last_holder(self) -> uuid.UUID | None:
        """The session that held the robot most recently, while no session holds it (its page
        keeps seeing the arm's state, e.g. the safe state after its e-stop); else None."""
        return self.machine.last_holder()

    def flush_writes(self, timeout_s: float = 5.0) -> None:
        """Wait until every queued write is done (tests, exports)."""
        self.writer.flush(timeout_s)

    def flush_recording(self, session_id: uuid.UUID, timeout_s: float = 5.0) -> None:
        """Write everything the session has recorded up to now, the rows its chunker still
        holds included (the recording goes on), and wait until it is written."""
        c = self.machine.current
        if c is not None and c.session_id == session_id:
            self.recorder.finish(c.session_id, c.recording)
        self.writer.flush(timeout_s)

    def flush_outcomes(self, timeout_s: float = 30.0) -> None:
        """Wait until every queued outcome computation is done (tests)."""
        self.outcomes.flush(timeout_s)

    # ------------------------------------------------------------------ transitions

    def transition(
        self, session_id: uuid.UUID, action: str, *, holder: str, user_id: uuid.UUID, actor: str
    ) -> SessionState:
        """Run ``action`` on the session (access already checked by the caller).

        Raises:
            SessionConflictError: illegal now (the message says why); nothing was changed.
                A :class:`~backend.app.sessions.CommandRefusedError` when the control process
                refused the command (its ``refusal`` says why).
            RobotUnavailableError: no control process.
        """
        return self.machine.transition(
            session_id, action, holder=holder, user_id=user_id, actor=actor
        )

    def heartbeat(self, session_id: uuid.UUID, *, holder: str) -> float:
        """Renew the lease; returns the seconds it now runs.

        Raises:
            SessionConflictError: this client does not hold the session's lease.
        """
        return self.machine.heartbeat(session_id, holder=holder)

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
                an exercise is running, or the control process refused it (its reason: a
                :class:`~backend.app.sessions.CommandRefusedError`); nothing was written.
            RobotUnavailableError: no control process.
        """
        return self.exercises.start(
            session_id,
            holder=holder,
            user_id=user_id,
            actor=actor,
            spec=spec,
            geometry=geometry,
            virtual_patient=virtual_patient,
        )

    def stop_exercise(
        self, session_id: uuid.UUID, *, holder: str, user_id: uuid.UUID, actor: str
    ) -> ExerciseRun:
        """End the running exercise (the arm holds where it is); returns its closed run.

        Raises:
            SessionConflictError: this client does not hold the session's lease, or no
                exercise is running.
            RobotUnavailableError: no control process (the run stays open).
        """
        return self.exercises.stop(session_id, holder=holder, user_id=user_id, actor=actor)

    def exercise_live(self, session_id: uuid.UUID) -> tuple[uuid.UUID | None, Any]:
        """The open run of the session that holds the robot and the control process's status
        of it (``ExerciseStatus``), or (None, None)."""
        return self.exercises.live(session_id)

    # ------------------------------------------------------------------ the rest

    def external_force(
        self, session_id: uuid.UUID, *, holder: str, f_n: tuple[float, float]
    ) -> None:
        """Simulated arm: the virtual patient's hand pushes the endpoint (N, base frame)."""
        with self.machine.lock:
            c = self.machine.holder_control(session_id, holder)
            self.bridge.robot.set_external_force(c.token, f_n)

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
        return self.prescriptions.change(
            session_id, holder=holder, user_id=user_id, actor=actor, request=request, result=result
        )

    def estop_now(self, *, actor: str) -> float:
        """Send the software e-stop and return at once (no lock, no database, no wait: the
        routes call it on the event loop before anything else, so a busy service does not
        delay it; the control process acts at its next cycle start). Returns when it was sent
        (monotonic s).

        Raises:
            RobotUnavailableError: no control process (the hardware e-stop still works).
        """
        return self.estops.now(actor=actor)

    def estop(
        self,
        session_id: uuid.UUID | None,
        *,
        actor: str,
        user_id: uuid.UUID,
        sent_at_s: float | None = None,
    ) -> bool:
        """Software e-stop from anyone allowed to see the session: the control process goes
        safe within a cycle; the session holding the robot is stopped (it resumes in place
        after acknowledge and arm). Returns whether one was stopped.
        ``sent_at_s``: :meth:`estop_now` already sent it then; this does the rest.

        Raises:
            RobotUnavailableError: no control process (the hardware e-stop still works).
        """
        return self.estops.abort(session_id, actor=actor, user_id=user_id, sent_at_s=sent_at_s)
