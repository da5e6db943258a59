"""The session machine, the prescription change and the e-stop over a scripted control
process (SQLite): what each transition sends, how a refusal (by its command id) leaves the
session, the pump's lease watchdog and the aborts."""

from __future__ import annotations

import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import select

from backend.app.db import Database
from backend.app.db.models import Prescription, SessionEvent, SessionState, TherapySession
from backend.app.robot import FaultCode, Refusal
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


def test_each_transition_sends_its_command_and_the_session_follows(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    assert go(manager, sid, "calibrate") is S.CALIBRATED
    assert robot.sent == ["Heartbeat", "SetLimits", "ConfirmCalibration"]
    assert manager.holds_lease(HOLDER)
    assert not manager.holds_lease("cred-2")
    assert go(manager, sid, "arm", "start", "pause", "resume") is S.RUNNING
    assert robot.sent[3:] == ["Arm", "SetPrescription", "Hold", "SetPrescription"]
    assert go(manager, sid, "end") is S.ENDED
    assert robot.sent[-1] == "Disarm"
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
        "the control process refused to arm: Arm: no fresh reading from both motors"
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
    with pytest.raises(SessionConflictError, match="missed_replies: motor 2 stopped answering"):
        go(manager, sid, "arm")
    assert "Arm" not in robot.sent
    assert go(manager, sid, "recover", "arm") is S.ARMED


def test_the_pump_heartbeats_while_the_lease_runs_and_aborts_when_it_ran_out(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm")
    c = manager.machine.current
    assert c is not None
    c.last_heartbeat_s = 0.0
    manager.machine.tick()
    manager.machine.tick()  # the period has not passed: no second heartbeat
    assert robot.sent[-1] == "Heartbeat"
    assert robot.sent.count("Heartbeat") == 2
    c.lease_expires_s = time.monotonic() - 0.01
    manager.machine.tick()
    assert robot.sent[-1] == "Disarm"
    row = stored(db, sid)
    assert row.state is S.ABORTED
    assert row.abort_reason is not None
    assert row.abort_reason.startswith("control lease lost")
    assert manager.control() is None
    assert manager.last_holder() == sid


def test_a_fault_of_the_control_process_aborts_the_armed_session(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm", "start")
    robot.latch(FaultCode.FORCE_LIMIT, "interaction force 61.0 N exceeds 60.0 N")
    manager.machine.tick()
    row = stored(db, sid)
    assert (row.state, row.abort_reason) == (
        S.ABORTED,
        "fault: force_limit: interaction force 61.0 N exceeds 60.0 N",
    )
    manager.flush_writes()
    with db.reader() as s:
        kinds = s.scalars(
            select(SessionEvent.kind).where(
                SessionEvent.session_id == sid, SessionEvent.source == "control"
            )
        ).all()
    assert "fault" in kinds  # the control process's events, recorded
    assert "armed" in kinds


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


def test_the_estop_aborts_the_session_once_the_control_process_reports_it(
    manager: SessionManager, db: Database, robot: ScriptedControl
) -> None:
    sid = seed_session(db, S.CREATED).id
    go(manager, sid, "calibrate", "arm")
    assert manager.estop(None, actor="res", user_id=uuid.uuid4()) is True
    assert robot.sent[-1] == "EStop"
    assert stored(db, sid).abort_reason == "e-stop by res"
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
