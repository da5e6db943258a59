"""The bridge to the control process: answers are matched by command id and typed reason,
never by their text (a scripted robot port stands in for the control process)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import replace

import pytest

from backend.app.robot import (
    CommandId,
    EventKind,
    FaultCode,
    Refusal,
    RobotEvent,
    RobotState,
)
from backend.app.sessions import CommandRefusedError, SessionConflictError
from backend.app.sessions import bridge as bridge_module
from backend.app.sessions.bridge import ControlBridge, _refused, refusal_words
from backend.control.messages import new_command_id
from tests.backend.app.sessions import helpers

STATE = replace(helpers.STATE, q_rad=(0.0, 0.0), calibrated=True, lease_held=True, simulated=True)

Answer = Callable[[str, CommandId], tuple[list[RobotEvent], RobotState | None]]


class ScriptedRobot:
    """The parts of the robot port the bridge uses; ``answer`` plays the control process:
    for each command (its name and id) the events it emits and the next snapshot."""

    available = True
    simulated = True

    def __init__(self, answer: Answer) -> None:
        self._answer = answer
        self._events: list[RobotEvent] = []
        self._state: RobotState | None = None
        self._lock = threading.Lock()
        self.sent: list[tuple[str, CommandId]] = []

    def _send(self, name: str) -> CommandId:
        cid = new_command_id()
        self.sent.append((name, cid))
        events, state = self._answer(name, cid)
        with self._lock:
            self._events.extend(events)
            if state is not None:
                self._state = state
        return cid

    def heartbeat(self, token: str) -> CommandId:
        return self._send("Heartbeat")

    def arm(self, token: str) -> CommandId:
        return self._send("Arm")

    def set_prescription(self, token: str, _p: object) -> CommandId:
        return self._send("SetPrescription")

    def latest(self) -> RobotState | None:
        return self._state

    def drain_events(self) -> list[RobotEvent]:
        with self._lock:
            out, self._events = self._events, []
        return out


def event(kind: EventKind, message: str, **kw: object) -> RobotEvent:
    return RobotEvent(0, time.monotonic(), kind, message, **kw)  # type: ignore[arg-type]


def make(answer: Answer) -> tuple[ScriptedRobot, ControlBridge]:
    robot = ScriptedRobot(answer)
    return robot, ControlBridge(robot)  # type: ignore[arg-type]


def test_a_refusal_of_the_command_raises_with_its_id_enum_and_message() -> None:
    def answer(name: str, cid: CommandId) -> tuple[list[RobotEvent], RobotState | None]:
        stranger = event(
            EventKind.COMMAND_REJECTED,
            "Arm: another's refusal",
            command_id=new_command_id(),
            refusal=Refusal.NO_LEASE,
        )
        ours = event(
            EventKind.COMMAND_REJECTED,
            "Arm: faults are latched: acknowledge (RECOVER) first",
            command_id=cid,
            refusal=Refusal.FAULTS_LATCHED,
        )
        return [stranger, ours], None

    robot, bridge = make(answer)
    t = time.monotonic()
    cid = robot.arm("tok")
    with pytest.raises(CommandRefusedError) as e:
        bridge.await_state((cid,), t, lambda st: st.armed, "the robot refused to arm")
    assert (e.value.command_id, e.value.refusal) == (cid, Refusal.FAULTS_LATCHED)
    assert (
        str(e.value) == "the robot refused to arm: an alarm is still latched: acknowledge it first"
    )
    assert isinstance(e.value, SessionConflictError)  # a 409 for the routes


def test_another_commands_refusal_never_fails_the_wait() -> None:
    """A refusal is matched by id: another command's (whatever its text) is not ours."""

    def answer(name: str, cid: CommandId) -> tuple[list[RobotEvent], RobotState | None]:
        other = event(
            EventKind.COMMAND_REJECTED,
            "Arm: the session does not hold the control lease",
            command_id=new_command_id(),
            refusal=Refusal.NO_LEASE,
        )
        armed = replace(STATE, t_monotonic_s=time.monotonic() + 0.001, armed=True)
        return [other], armed

    robot, bridge = make(answer)
    t = time.monotonic()
    cid = robot.arm("tok")
    bridge.await_state((cid,), t, lambda st: st.armed, "the robot refused to arm")


def test_a_fault_fails_the_wait_and_silence_times_out(monkeypatch: pytest.MonkeyPatch) -> None:
    def fault(name: str, cid: CommandId) -> tuple[list[RobotEvent], RobotState | None]:
        return [event(EventKind.FAULT, "e-stop from key", fault=FaultCode.ESTOP)], None

    robot, bridge = make(fault)
    t = time.monotonic()
    cid = robot.arm("tok")
    with pytest.raises(SessionConflictError, match="refused to arm: fault e-stop from key") as e:
        bridge.await_state((cid,), t, lambda st: st.armed, "the robot refused to arm")
    assert not isinstance(e.value, CommandRefusedError)
    monkeypatch.setattr(bridge_module, "WAIT_S", 0.2)
    robot, bridge = make(lambda name, cid: ([], None))
    t = time.monotonic()
    cid = robot.arm("tok")
    with pytest.raises(SessionConflictError, match="no answer from the control process"):
        bridge.await_state((cid,), t, lambda st: st.armed, "arm")


def test_an_ack_counts_only_for_the_command_it_answers(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(bridge_module, "WAIT_S", 0.3)
    acks: dict[str, bool] = {"ours": False}

    def answer(name: str, cid: CommandId) -> tuple[list[RobotEvent], RobotState | None]:
        answered = cid if acks["ours"] else new_command_id()
        return [event(EventKind.PRESCRIPTION, "hybrid prescription", command_id=answered)], None

    robot, bridge = make(answer)
    t = time.monotonic()
    cid = robot.set_prescription("tok", None)
    with pytest.raises(SessionConflictError, match="no answer"):
        bridge.await_ack(cid, t, EventKind.PRESCRIPTION, "refused")
    acks["ours"] = True
    t = time.monotonic()
    cid = robot.set_prescription("tok", None)
    bridge.await_ack(cid, t, EventKind.PRESCRIPTION, "refused")


def test_the_lease_is_granted_by_the_answer_to_one_of_its_heartbeats(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(bridge_module, "WAIT_S", 0.5)
    beats: list[CommandId] = []

    def answer(name: str, cid: CommandId) -> tuple[list[RobotEvent], RobotState | None]:
        beats.append(cid)
        if len(beats) < 3:  # a previous session's lease runs out meanwhile
            return [
                event(
                    EventKind.COMMAND_REJECTED,
                    "Heartbeat: another session holds the control lease",
                    command_id=cid,
                    refusal=Refusal.LEASE_TAKEN,
                )
            ], None
        return [event(EventKind.LEASE_ACQUIRED, "control lease acquired", command_id=cid)], None

    _robot, bridge = make(answer)
    bridge.acquire_lease("tok", period_s=0.01)
    assert len(beats) == 3

    def someone_else(name: str, cid: CommandId) -> tuple[list[RobotEvent], RobotState | None]:
        granted = event(
            EventKind.LEASE_ACQUIRED, "control lease acquired", command_id=new_command_id()
        )
        return [granted], None

    _robot, bridge = make(someone_else)
    with pytest.raises(SessionConflictError, match="did not grant the control lease"):
        bridge.acquire_lease("tok", period_s=0.01)


def test_drained_events_reach_the_listeners_and_stay_for_the_waits() -> None:
    robot, bridge = make(
        lambda name, cid: ([event(EventKind.ARMED, "armed", command_id=cid)], None)
    )
    seen: list[RobotEvent] = []
    bridge.listen(seen.extend)
    t = time.monotonic()
    cid = robot.arm("tok")
    assert [e.command_id for e in bridge.events_since(t)] == [cid]
    assert [e.command_id for e in seen] == [cid]
    assert bridge.events_since(time.monotonic() + 1.0) == []
    assert [e.command_id for e in bridge.events_since(t)] == [cid]  # kept, not drained twice
    assert len(seen) == 1


def test_refusals_read_in_the_therapists_words() -> None:
    """A refusal the service has words for is said in them; the others keep the control
    process's own sentence without the command's class name; the moving arm says what to do."""
    latched = event(
        EventKind.COMMAND_REJECTED,
        "Arm: faults are latched: acknowledge (RECOVER) first",
        refusal=Refusal.FAULTS_LATCHED,
    )
    assert refusal_words(latched) == "an alarm is still latched: acknowledge it first"
    off = event(
        EventKind.COMMAND_REJECTED,
        "ConfirmCalibration: calibration refused: joint 1 reads 40.0 deg, more than 13.5 deg "
        "from its reference 0.0 deg; bring the arm to the reference pose",
        refusal=Refusal.OFF_CALIBRATION_REFERENCE,
    )
    assert refusal_words(off).startswith("calibration refused: joint 1 reads 40.0 deg")
    for e in (latched, off):
        assert "RECOVER" not in refusal_words(e)
        assert not refusal_words(e).startswith(("Arm", "ConfirmCalibration"))
    moving = event(
        EventKind.COMMAND_REJECTED,
        "Arm: the arm is moving (29 deg/s, at most 20 deg/s to arm)",
        refusal=Refusal.ARM_MOVING,
    )
    err = _refused("the robot refused to arm", moving, new_command_id())
    assert str(err) == (
        "the robot refused to arm: the arm is moving (29 deg/s, at most 20 deg/s to arm): "
        "let the arm come to rest, then arm"
    )
