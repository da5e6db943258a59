"""The bridge to the control process: commands out, their answers matched by id, snapshots
and waits (layer: backend app).

Every command the robot port sends returns its id; the control process's acknowledgement or
refusal of it carries that id (and a refusal a :class:`~backend.app.robot.Refusal`). A wait
here ends on the snapshot the caller asks for, on the refusal of *its* command (raised as
:class:`CommandRefusedError` with the enum and the control process's message), on a fault,
or after :data:`WAIT_S`. The events drained here are kept for a while (the waits read them)
and handed to the listeners (the recording of the session that holds the robot).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Collection

from backend.app.robot import (
    CommandId,
    EventKind,
    Refusal,
    RobotEvent,
    RobotPort,
    RobotState,
    RobotUnavailableError,
)
from backend.app.sessions.errors import SessionConflictError

__all__ = [
    "REFUSAL_WORDS",
    "WAIT_S",
    "CommandRefusedError",
    "ControlBridge",
    "Quiet",
    "refusal_words",
]

WAIT_S = 3.0
"""How long the control process may take to answer a command."""
_POLL_S = 0.01
_RECENT = 500


class CommandRefusedError(SessionConflictError):
    """The control process refused a command (409): ``refusal`` says why (for code), the
    message says it for people.

    Attributes:
        command_id: the refused command.
        refusal: the control process's reason.
    """

    def __init__(self, message: str, *, command_id: CommandId, refusal: Refusal) -> None:
        super().__init__(message)
        self.command_id = command_id
        self.refusal = refusal


class Quiet:
    """Best effort: a missing control process must not stop the caller going safe."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, et: type[BaseException] | None, *_: object) -> bool:
        return et is not None and issubclass(et, RobotUnavailableError)


Listener = Callable[[list[RobotEvent]], None]


class ControlBridge:
    """The robot port, its recent events, and the waits for answers (thread-safe)."""

    def __init__(self, robot: RobotPort) -> None:
        self.robot = robot
        self._recent: collections.deque[RobotEvent] = collections.deque(maxlen=_RECENT)
        self._lock = threading.Lock()
        self._listeners: list[Listener] = []

    def listen(self, listener: Listener) -> None:
        """Hand every drained batch of events to ``listener`` (in the draining thread)."""
        self._listeners.append(listener)

    def latest(self) -> RobotState | None:
        return self.robot.latest()

    def drain(self) -> list[RobotEvent]:
        """Take the control process's new events (kept for the waits, given to listeners)."""
        events = self.robot.drain_events()
        if events:
            with self._lock:
                self._recent.extend(events)
            for listener in self._listeners:
                listener(events)
        return events

    def events_since(self, t_s: float) -> list[RobotEvent]:
        """The events at or after ``t_s`` (monotonic s), newly drained ones included."""
        self.drain()
        with self._lock:
            return [e for e in self._recent if e.t_monotonic_s >= t_s]

    def await_state(
        self,
        commands: Collection[CommandId],
        t_sent: float,
        ok: Callable[[RobotState], bool],
        what: str,
    ) -> None:
        """Wait until a snapshot taken after ``t_sent`` (when ``commands`` were sent)
        satisfies ``ok``.

        Raises:
            CommandRefusedError: one of ``commands`` was refused (``what``: its message).
            SessionConflictError: a fault, or no answer within :data:`WAIT_S`.
            RobotUnavailableError: the control process ended meanwhile.
        """
        deadline = t_sent + WAIT_S
        while time.monotonic() < deadline:
            self._check_alive()
            st = self.robot.latest()
            if st is not None and st.t_monotonic_s > t_sent and ok(st):
                return
            events = self.events_since(t_sent)
            refused = _refusal(events, commands)
            if refused is not None and refused.command_id is not None:
                raise _refused(what, refused, refused.command_id)
            faults = [e for e in events if e.kind is EventKind.FAULT]
            if faults:
                raise SessionConflictError(f"{what}: fault {faults[-1].message}")
            time.sleep(_POLL_S)
        raise SessionConflictError(f"{what}: no answer from the control process in {WAIT_S:.0f} s")

    def await_ack(self, command_id: CommandId, t_sent: float, kind: EventKind, what: str) -> None:
        """Wait for the ``kind`` event that acknowledges the command.

        Raises:
            CommandRefusedError: the command was refused.
            SessionConflictError: a fault, or no answer within :data:`WAIT_S`.
            RobotUnavailableError: the control process ended meanwhile.
        """
        deadline = t_sent + WAIT_S
        while time.monotonic() < deadline:
            self._check_alive()
            for e in self.events_since(t_sent):
                if e.kind is EventKind.COMMAND_REJECTED and e.answers(command_id):
                    raise _refused(what, e, command_id)
                if e.kind is EventKind.FAULT:
                    raise SessionConflictError(f"{what}: {e.message}")
                if e.kind is kind and e.answers(command_id):
                    return
            time.sleep(_POLL_S)
        raise SessionConflictError(f"{what}: no answer from the control process in {WAIT_S:.0f} s")

    def acquire_lease(self, token: str, *, period_s: float) -> None:
        """Heartbeat ``token`` every ``period_s`` until the control process grants it the
        lease (a previous session's lease may still be running out, < 1 s).

        Raises:
            SessionConflictError: not granted within :data:`WAIT_S`.
            RobotUnavailableError: no control process.
        """
        t_sent = time.monotonic()
        deadline = t_sent + WAIT_S
        sent: set[CommandId] = set()
        while True:
            sent.add(self.robot.heartbeat(token))
            time.sleep(period_s)
            self._check_alive()
            if _answered(self.events_since(t_sent), sent, EventKind.LEASE_ACQUIRED):
                return
            if time.monotonic() > deadline:
                raise SessionConflictError("the control process did not grant the control lease")

    def _check_alive(self) -> None:
        """A wait ends at once when the control process is gone (it will never answer), so
        that the caller releases the session lock for the supervision's abort."""
        if not self.robot.available:
            link = self.robot.link()
            raise RobotUnavailableError(
                "the control process stopped" if link.up else link.reason(time.monotonic())
            )


def _refusal(events: list[RobotEvent], commands: Collection[CommandId]) -> RobotEvent | None:
    refused = [
        e for e in events if e.kind is EventKind.COMMAND_REJECTED and e.command_id in commands
    ]
    return refused[-1] if refused else None


REFUSAL_WORDS: dict[Refusal, str] = {
    Refusal.NO_LEASE: "this session no longer holds the robot",
    Refusal.LEASE_TAKEN: "another session holds the robot",
    Refusal.NOT_ARMED: "the motors are not armed: arm them first",
    Refusal.ALREADY_ARMED: "the motors are already armed",
    Refusal.FAULTS_LATCHED: "an alarm is still latched: acknowledge it first",
    Refusal.NO_FRESH_READING: (
        "the motors are not answering: check the robot's power and its cable"
    ),
    Refusal.OUTSIDE_WALLS: (
        "the arm is outside the patient's range of motion: guide it back inside first"
    ),
    Refusal.NOT_CALIBRATED: "the robot is not calibrated: calibrate first",
    Refusal.CALIBRATION_WHILE_ARMED: "calibrate with the motors disarmed",
    Refusal.EXERCISE_RUNNING: "an exercise is running: stop it first",
    Refusal.NO_EXERCISE: "no exercise is running",
    Refusal.NO_STIFFNESS: "start the therapy (stiffness) before an exercise",
}
"""What the therapist reads for a refusal; the others carry the control process's own
sentence, which already names the reading or the limit (e.g. the arm's speed, a joint's
angle off its calibration reference, the device e-stop)."""


def refusal_words(e: RobotEvent) -> str:
    """The refusal in the therapist's words (without the command's class name)."""
    if e.refusal is not None and e.refusal in REFUSAL_WORDS:
        return REFUSAL_WORDS[e.refusal]
    head, sep, rest = e.message.partition(": ")
    return rest if sep and head.isidentifier() and head[:1].isupper() else e.message


def _refused(what: str, e: RobotEvent, command_id: CommandId) -> CommandRefusedError:
    words = refusal_words(e)
    if e.refusal is Refusal.ARM_MOVING:
        words += ": let the arm come to rest, then arm"
    return CommandRefusedError(
        f"{what}: {words}",
        command_id=command_id,
        refusal=Refusal.UNKNOWN_COMMAND if e.refusal is None else e.refusal,
    )


def _answered(events: list[RobotEvent], ids: Collection[CommandId], kind: EventKind) -> bool:
    return any(e.kind is kind and e.command_id in ids for e in events)
