"""Starting and stopping exercises in the running session (layer: backend app).

Exercises run only in a running session, started and stopped by the lease holder. A run is
written (:mod:`.runs`) only once the control process confirmed its start — the EXERCISE
``started`` event answering the command, or a snapshot running the spec; its refusal (by the
command's id) is the conflict's reason. The control process's exercise events (trials, every
assistance adaptation) are session events like all others.
"""

from __future__ import annotations

import logging
import time
import uuid
from typing import TYPE_CHECKING, Any

from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import ExerciseRun, SessionState
from backend.app.exercise_runs import describe, spec_to_json, virtual_patient_to_json
from backend.app.robot import STIFFNESS_MODES, CommandId, EventKind, ExercisePhase, Refusal
from backend.app.sessions.bridge import CommandRefusedError, ControlBridge, Quiet, refusal_words
from backend.app.sessions.errors import SessionConflictError
from backend.app.sessions.runs import ExerciseRuns, note_status
from backend.exercises import ExerciseSpec, VirtualPatientParams

if TYPE_CHECKING:
    from backend.app.sessions.machine import SessionMachine
    from backend.app.sessions.state import Holding

__all__ = ["EXERCISE_WAIT_S", "Exercises"]

_log = logging.getLogger(__name__)

EXERCISE_WAIT_S = 2.0
"""How long the control process may take to confirm an exercise's start or stop."""
_POLL_S = 0.01


class Exercises:
    """:meth:`start`, :meth:`stop` and :meth:`live` (see the module docstring)."""

    def __init__(
        self, db: Database, machine: SessionMachine, bridge: ControlBridge, runs: ExerciseRuns
    ) -> None:
        self._db = db
        self._machine = machine
        self._bridge = bridge
        self._robot = bridge.robot
        self._runs = runs

    def start(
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
        """See :meth:`backend.app.sessions.SessionManager.start_exercise`."""
        m = self._machine
        with m.lock:
            state, patient_id = m.state_of(session_id)
            if state is not SessionState.RUNNING:
                raise SessionConflictError(
                    f"the session is {state}: an exercise needs a running session (start or "
                    "resume it first)"
                )
            c = m.holder_control(session_id, holder)
            st = self._robot.latest()
            # A finished exercise (holding its last target) or the glide back after a stop
            # may be replaced: the control process ramps from its live law into the new one.
            unfinished = st is not None and st.exercise is not None and not st.exercise.finished
            if c.run.exercise_id is not None or unfinished:
                raise SessionConflictError("an exercise is already running: stop it first")
            if st is not None and st.mode not in STIFFNESS_MODES:
                raise SessionConflictError(
                    f"the arm is in {st.mode}, not in the session's stiffness prescription (an "
                    "exercise ended into HOLD): pause and resume the session first"
                )
            t = time.monotonic()
            cid = self._robot.start_exercise(c.token, spec, virtual_patient)
            try:
                self._await_start(cid, t, spec)
            except SessionConflictError:
                with Quiet():  # it may still start late: never leave it running unrecorded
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
                self._runs.write_start(run, state, patient_id, actor, user_id, spec)
            except BaseException:
                with Quiet():
                    self._robot.stop_exercise(c.token)
                raise
            self._runs.opened(c.run, run.id, t)
            _log.info("session %s: exercise %s started (%s)", session_id, run.id, describe(spec))
            return run

    def stop(
        self, session_id: uuid.UUID, *, holder: str, user_id: uuid.UUID, actor: str
    ) -> ExerciseRun:
        """See :meth:`backend.app.sessions.SessionManager.stop_exercise`."""
        m = self._machine
        with m.lock:
            c = m.holder_control(session_id, holder)
            st = self._robot.latest()
            note_status(c.run, st)
            live = st is not None and st.exercise is not None
            if c.run.exercise_id is None and not live:
                raise SessionConflictError("no exercise is running in this session")
            t = time.monotonic()
            run_id = self._runs.take(c.run)  # before the control process's stop event
            try:
                cid = self._robot.stop_exercise(c.token)
            except BaseException:
                self._runs.restore(c.run, run_id)
                raise
            self._await_stop(c, cid, t)
            if run_id is not None:
                self._runs.write_end(
                    run_id,
                    f"stopped by {actor}",
                    c.run.exercise_status,
                    actor=actor,
                    user_id=user_id,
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

    def live(self, session_id: uuid.UUID) -> tuple[uuid.UUID | None, Any]:
        """See :meth:`backend.app.sessions.SessionManager.exercise_live`."""
        c = self._machine.current
        if c is None or c.session_id != session_id or c.run.exercise_id is None:
            return None, None
        st = self._robot.latest()
        return c.run.exercise_id, None if st is None else st.exercise

    def _await_start(self, cid: CommandId, t_sent: float, spec: ExerciseSpec) -> None:
        """Wait for the control process to confirm the start (the EXERCISE ``started`` event
        answering ``cid`` or a snapshot running this spec); its refusal is the conflict's
        reason."""
        deadline = t_sent + EXERCISE_WAIT_S
        confirmed = False
        while time.monotonic() < deadline:
            for e in self._bridge.events_since(t_sent):
                if e.kind is EventKind.COMMAND_REJECTED and e.answers(cid):
                    raise CommandRefusedError(
                        f"the robot refused the exercise: {refusal_words(e)}",
                        command_id=cid,
                        refusal=Refusal.UNKNOWN_COMMAND if e.refusal is None else e.refusal,
                    )
                if e.kind is EventKind.FAULT:
                    raise SessionConflictError(f"the exercise did not start: fault {e.message}")
                started = e.exercise is ExercisePhase.STARTED and e.answers(cid)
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
            time.sleep(_POLL_S)
        if confirmed:
            return
        raise SessionConflictError(
            f"the control process did not confirm the exercise in {EXERCISE_WAIT_S:.0f} s"
        )

    def _await_stop(self, c: Holding, cid: CommandId, t_sent: float) -> None:
        """Wait (best effort) until the control process no longer runs an exercise, keeping
        its last status (a trial may end between the request and the stop)."""
        deadline = t_sent + EXERCISE_WAIT_S
        t_end_s = t_sent  # the stop event's time, once seen
        while time.monotonic() < deadline:
            st = self._robot.latest()
            note_status(c.run, st)
            for e in self._bridge.events_since(t_sent):
                if e.exercise is not None and e.exercise.ends:
                    t_end_s = max(t_end_s, e.t_monotonic_s)
                if e.kind is EventKind.COMMAND_REJECTED and e.answers(cid):
                    _log.info("StopExercise answered: %s", e.message)
                    return
            # Done when a snapshot from after the stop (and after its event: snapshots and
            # events come on separate channels) no longer shows the exercise; the next request
            # then sees it gone.
            if st is not None and st.t_monotonic_s > t_end_s and st.exercise is None:
                return
            time.sleep(_POLL_S)
        _log.warning("the control process did not confirm the exercise's stop")
