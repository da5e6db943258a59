"""Therapy sessions on the robot (layer: backend app).

States: created → calibrated → armed → running ⇄ paused → ended; an e-stop or a fault
stops an active session (``stopped``: acknowledge, arm, resume, the same session and
recording); the loss of the control lease or of the control process, or the service stopping,
aborts it (:data:`.state.STOP_OR_ABORT`). Illegal transitions are
:class:`SessionConflictError` (409). One session at a time holds the robot: from *calibrate* on,
the client (the therapist's login or token) that calibrated holds the **control lease**,
renewed by ``POST /sessions/{id}/heartbeat``; the service then sends the control process a
heartbeat every ``control_heartbeat_period_s``. When the lease runs out the service stops
heartbeating and disarms, so the control process goes to its safe state even if the service
itself hangs.

:class:`SessionManager` is the facade the routes and the 3D view call. Its parts, one concern
each:

- :mod:`.state` — the transition table, the holding session and its lease (pure values);
- :mod:`.machine` — the transitions against the database and the control process, the lease
  watchdog (the pump's cycle), aborts;
- :mod:`.bridge` — commands out, their answers matched by command id (a refusal is a
  :class:`CommandRefusedError` with its :class:`~backend.app.robot.Refusal`), waits;
- :mod:`.writer` / :mod:`.recorder` — the one database writer thread; the black box chunked
  per ``chunk_period_s`` and the control process's events, as the session's recording;
- :mod:`.runs` / :mod:`.exercises` — exercise-run bookkeeping; starting and stopping
  exercises;
- :mod:`.outcomes` — the outcome measures of an ended or aborted session (their own thread);
- :mod:`.prescription` — changing a session's prescription;
- :mod:`.estop` — the software e-stop;
- :mod:`.idle` — sessions nobody started are ended, never left ``created``.

A new transition touches two places: a :class:`Transition` member with its row of
:data:`ACTIONS` (:mod:`.state`), and, when it commands the control process, a branch of
:meth:`.machine.SessionMachine._act`.
"""

from backend.app.sessions.bridge import CommandRefusedError
from backend.app.sessions.errors import SessionConflictError
from backend.app.sessions.manager import SessionManager
from backend.app.sessions.prescription import robot_prescription
from backend.app.sessions.recorder import recording_stats, require_recording
from backend.app.sessions.state import ACTIONS, ACTIVE, ARMED_STATES, ControlView, Transition

__all__ = [
    "ACTIONS",
    "ACTIVE",
    "ARMED_STATES",
    "CommandRefusedError",
    "ControlView",
    "SessionConflictError",
    "SessionManager",
    "Transition",
    "recording_stats",
    "require_recording",
    "robot_prescription",
]
