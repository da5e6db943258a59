"""The session machine, the prescription change and the e-stop over a scripted control
process (SQLite): what each transition sends, how a refusal (by its command id) leaves the
session, the pump's lease watchdog and the aborts."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import pytest
from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import Prescription, SessionEvent, SessionState, TherapySession
from backend.app.robot import DeviceEStopState, FaultCode, Refusal
from backend.app.sessions import CommandRefusedError, SessionConflictError, SessionManager
from backend.app.settings import Settings
from tests.backend.app.conftest import make_settings
from tests.backend.app.sessions.helpers import REQUEST, RESULT, ScriptedControl, seed_session

S = SessionState
HOLDER = "cred-1"


@pytest.fixture
def robot() -> ScriptedControl:
    return ScriptedControl()


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return make_settings(tmp_path, lease_timeout_s=30.0)


@pytest.fixture
def manager(settings: Settings, db: Database, robot: ScriptedControl) -> Iterator[SessionManager]:
    """The manager without its threads (the tests run the pump's cycle themselves)."""
    m = SessionManager(settings, db, robot)  # type: ignore[arg-type]
    m.writer.start()
    m.outcomes.start()
    yield m
    m.outcomes.stop()
    m.writer.stop()


def go(m: SessionManager, sid: uuid.UUID, *actions: str) -> SessionState:
    state = S.CREATED
    for action in actions:
        state = m.transition(sid, action, holder=HOLDER, user_id=uuid.uuid4(), actor="ther")
    return state


def stored(db: Database, sid: uuid.UUID) -> TherapySession:
    with db.reader() as s:
        row = s.get(TherapySession, sid)
        assert row is not None
        return row


def commands(robot: ScriptedControl) -> list[str]:
    """What the robot was sent besides heartbeats (one renews the lease ahead of each
    transition's command: see ``SessionMachine._act``)."""
    return [c for c in robot.sent if c != "Heartbeat"]


def test_each_transition_sends_its_command_and_the_session_follows(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    assert go(manager, sid, "calibrate") is S.CALIBRATED
    assert robot.sent[0] == "Heartbeat"  # the lease first
    assert robot.sent[-3:] == ["Heartbeat", "SetLimits", "ConfirmCalibration"]
    assert manager.holds_lease(HOLDER)
    assert not manager.holds_lease("cred-2")
    assert go(manager, sid, "arm", "start", "pause", "resume") is S.RUNNING
    assert commands(robot)[2:] == ["Arm", "SetPrescription", "Hold", "SetPrescription"]
    assert go(manager, sid, "end") is S.ENDED
    assert robot.sent[-2:] == ["Disarm", "ReleaseLease"]  # safe, then the lease back
    assert manager.control() is None
    assert manager.last_holder() == sid
    assert stored(db, sid).state is S.ENDED


def test_a_refused_command_is_a_409_with_its_reason_and_changes_nothing(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate")
    robot.refuse["Arm"] = (Refusal.NO_FRESH_READING, "no fresh reading from both motors")
    with pytest.raises(CommandRefusedError) as e:
        go(manager, sid, "arm")
    assert e.value.refusal is Refusal.NO_FRESH_READING
    assert str(e.value) == (
        "the robot refused to arm: the motors are not answering: check the robot's power "
        "and its cable"
    )
    assert stored(db, sid).state is S.CALIBRATED
    view = manager.control()
    assert view is not None
    assert view.state is S.CALIBRATED
    del robot.refuse["Arm"]
    assert go(manager, sid, "arm") is S.ARMED


def test_latched_faults_refuse_arming_before_anything_is_sent(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate")
    robot.latch(FaultCode.MISSED_REPLIES, "motor 2 stopped answering")
    with pytest.raises(SessionConflictError, match="motor 2 stopped answering"):
        go(manager, sid, "arm")
    assert "Arm" not in robot.sent
    assert go(manager, sid, "recover", "arm") is S.ARMED


def test_a_pressed_device_estop_refuses_arming_with_its_reason_before_anything_is_sent(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate")
    robot.latch(FaultCode.ESTOP, "e-stop from the e-stop button on the robot")
    robot.state = replace(robot.state, device_estop=DeviceEStopState.PRESSED)
    with pytest.raises(SessionConflictError) as e:
        go(manager, sid, "arm")
    assert str(e.value) == "the device e-stop is pressed — release it first"
    assert "Arm" not in robot.sent
    robot.state = replace(robot.state, device_estop=DeviceEStopState.RELEASED)
    assert go(manager, sid, "recover", "arm") is S.ARMED


def test_the_pump_heartbeats_while_the_lease_runs_and_aborts_when_it_ran_out(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm")
    c = manager.machine.current
    assert c is not None
    c.last_heartbeat_s = 0.0
    n_beats = robot.sent.count("Heartbeat")
    manager.machine.tick()
    manager.machine.tick()  # the period has not passed: no second heartbeat
    assert robot.sent[-1] == "Heartbeat"
    assert robot.sent.count("Heartbeat") == n_beats + 1
    c.lease_expires_s = time.monotonic() - 0.01
    manager.machine.tick()
    assert robot.sent[-2:] == ["Disarm", "ReleaseLease"]
    row = stored(db, sid)
    assert row.state is S.ABORTED
    assert row.abort_reason is not None
    assert row.abort_reason.startswith("control lease lost")
    assert manager.control() is None
    assert manager.last_holder() == sid


def test_a_fault_of_the_control_process_stops_the_session_and_it_resumes_in_place(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm", "start")
    robot.latch(FaultCode.FORCE_LIMIT, "interaction force 61.0 N exceeds 60.0 N")
    manager.machine.tick()
    row = stored(db, sid)
    assert (row.state, row.stop_reason, row.stops) == (
        S.STOPPED,
        "interaction force 61.0 N exceeds 60.0 N",
        1,
    )
    assert row.abort_reason is None
    assert not row.needs_calibration
    view = manager.control()
    assert view is not None
    assert view.session_id == sid
    assert go(manager, sid, "recover", "arm", "resume") is S.RUNNING
    assert commands(robot)[-3:] == ["Recover", "Arm", "SetPrescription"]
    assert stored(db, sid).state is S.RUNNING
    manager.flush_writes()
    with db.reader() as s:
        events = s.scalars(
            select(SessionEvent).where(SessionEvent.session_id == sid).order_by(SessionEvent.id)
        ).all()
    kinds = [(e.source, e.kind) for e in events]
    assert ("control", "fault") in kinds  # the control process's events, recorded
    assert ("control", "armed") in kinds
    service = [e.kind for e in events if e.source == "service"]
    assert service[-4:] == ["stopped", "recover", "arm", "resume"]
    stop = next(e for e in events if e.kind == "stopped")
    resume = next(e for e in events if e.kind == "resume")
    assert stop.t_monotonic_s is not None
    assert resume.t_monotonic_s is not None
    assert stop.t_monotonic_s < resume.t_monotonic_s  # the stretch without motion


def test_a_fault_that_puts_the_zero_in_doubt_needs_calibrate_before_arming(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm", "start")
    robot.latch(FaultCode.MOTOR_ERROR, "shoulder: error code 5 (encoder fault)")
    manager.machine.tick()
    row = stored(db, sid)
    assert (row.state, row.needs_calibration) == (S.STOPPED, True)
    with pytest.raises(SessionConflictError, match="calibrate again"):
        go(manager, sid, "recover")
    assert stored(db, sid).state is S.STOPPED
    n_sent = len(commands(robot))
    assert go(manager, sid, "calibrate") is S.CALIBRATED
    assert commands(robot)[n_sent:] == ["Recover", "ConfirmCalibration"]
    assert not stored(db, sid).needs_calibration
    assert go(manager, sid, "arm", "resume") is S.RUNNING


def test_an_estop_before_arming_stops_the_session_and_calibration_holds(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate")
    robot.estop("", "the device's e-stop input")
    assert manager.estop(sid, actor="ther", user_id=uuid.uuid4()) is True
    row = stored(db, sid)
    assert (row.state, row.needs_calibration) == (S.STOPPED, False)
    with pytest.raises(SessionConflictError, match="cannot arm a session that is stopped"):
        go(manager, sid, "arm")
    assert go(manager, sid, "recover", "arm", "start") is S.RUNNING


def test_the_control_processs_lost_heartbeat_aborts_the_session(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm", "start")
    robot.latch(FaultCode.HEARTBEAT_LOST, "no heartbeat from the service for 0.5 s")
    manager.machine.tick()
    assert stored(db, sid).state is S.ABORTED
    assert manager.control() is None


def test_the_control_process_dying_aborts_a_stopped_session(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm")
    robot.latch(FaultCode.ESTOP, "e-stop from the device")
    manager.machine.tick()
    assert stored(db, sid).state is S.STOPPED
    robot.lose("stopped unexpectedly (killed by signal 9, SIGKILL)")
    row = stored(db, sid)
    assert row.state is S.ABORTED
    assert row.abort_reason is not None
    assert row.abort_reason.startswith("the control process stopped unexpectedly")


def test_resume_from_armed_is_for_a_session_that_had_started(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm")
    with pytest.raises(SessionConflictError, match="has not started yet: start it"):
        go(manager, sid, "resume")
    assert go(manager, sid, "start") is S.RUNNING


@pytest.mark.parametrize("actions", [("calibrate",), ("calibrate", "arm", "start")])
def test_the_end_of_the_control_process_aborts_the_session_holding_it_naming_the_cause(
    manager: SessionManager, db: Database, robot: ScriptedControl, actions: tuple[str, ...]
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, *actions)
    robot.lose("stopped unexpectedly (killed by signal 9, SIGKILL)")
    row = stored(db, sid)
    assert row.state is S.ABORTED
    assert row.abort_reason is not None
    assert row.abort_reason.startswith(
        "the control process stopped unexpectedly (killed by signal 9, SIGKILL)"
    )
    assert "calibrate again" in row.abort_reason
    assert manager.control() is None
    with db.reader() as s:
        events = s.scalars(
            select(SessionEvent.message).where(
                SessionEvent.session_id == sid, SessionEvent.kind == "aborted"
            )
        ).all()
    assert events == [row.abort_reason]
    manager.machine.tick()  # the pump's back-stop finds nothing more to do
    assert stored(db, sid).state is S.ABORTED


def test_the_estop_stops_the_session_once_the_control_process_reports_it(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm")
    assert manager.estop(None, actor="res", user_id=uuid.uuid4()) is True
    assert robot.sent[-1] == "EStop"
    row = stored(db, sid)
    assert (row.state, row.stop_reason, row.abort_reason) == (S.STOPPED, "e-stop by res", None)
    assert manager.estop(None, actor="res", user_id=uuid.uuid4()) is True  # still holds it
    assert stored(db, sid).stops == 1  # a second press while stopped is no second stop
    go(manager, sid, "end")
    assert manager.estop(None, actor="res", user_id=uuid.uuid4()) is False  # none holds it


def test_a_running_sessions_prescription_is_written_once_the_control_process_took_it(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    seeded = seed_session(db, S.CREATED)
    sid = seeded.id
    go(manager, sid, "calibrate", "arm", "start")
    robot.refuse["SetPrescription"] = (Refusal.EXERCISE_RUNNING, "an exercise is running")

    def change() -> Prescription:
        return manager.change_prescription(
            sid,
            holder=HOLDER,
            user_id=seeded.therapist_id,
            actor="ther",
            request=REQUEST,
            result=RESULT,
        )

    with pytest.raises(CommandRefusedError) as e:
        change()
    assert e.value.refusal is Refusal.EXERCISE_RUNNING
    with db.reader() as s:
        assert len(s.scalars(select(Prescription)).all()) == 1  # nothing written
    del robot.refuse["SetPrescription"]
    new = change()
    assert new.version == 2
    assert stored(db, sid).prescription_id == new.id
    view = manager.control()
    assert view is not None
    assert view.prescription_id == new.id
