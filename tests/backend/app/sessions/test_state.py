"""The session state machine and the lease as values (no database, no control process)."""

from __future__ import annotations

import uuid

import pytest

from backend.app.db.models import SessionState as S
from backend.app.recording import Chunker
from backend.app.sessions import SessionConflictError
from backend.app.sessions.recorder import Recording
from backend.app.sessions.state import ACTIONS, ACTIVE, Holding, Transition, check_transition


def holding(**kw: object) -> Holding:
    args: dict[str, object] = {
        "session_id": uuid.uuid4(),
        "patient_id": uuid.uuid4(),
        "token": "tok",
        "holder": "cred-1",
        "holder_user": uuid.uuid4(),
        "lease_expires_s": 100.0,
        "state": S.CALIBRATED,
        "recording": Recording(Chunker(1.0)),
        **kw,
    }
    return Holding(**args)  # type: ignore[arg-type]


def test_every_transition_leads_where_the_table_says_and_only_from_its_states() -> None:
    for action, (allowed, target) in ACTIONS.items():
        for state in S:
            if state in allowed:
                assert check_transition(action, state) is target
            else:
                with pytest.raises(SessionConflictError, match=f"cannot {action} a session"):
                    check_transition(action, state)


def test_a_refused_transition_says_where_it_is_allowed_from() -> None:
    with pytest.raises(SessionConflictError) as e:
        check_transition("start", S.CALIBRATED)
    assert str(e.value) == "cannot start a session that is calibrated (allowed from: armed)"
    with pytest.raises(ValueError, match="not a valid Transition"):
        check_transition("jump", S.CREATED)


def test_the_routes_typed_action_is_the_table() -> None:
    assert set(ACTIONS) == set(Transition)
    assert check_transition(Transition.ARM, S.CALIBRATED) is check_transition("arm", S.CALIBRATED)


def test_the_session_cycle_through_the_table() -> None:
    state = S.CREATED
    for action in ("calibrate", "recover", "arm", "start", "pause", "resume", "pause", "end"):
        state = check_transition(action, state)
    assert state is S.ENDED
    assert all(s in ACTIONS[Transition.END][0] for s in ACTIVE | {S.CREATED})


def test_the_lease_is_held_by_its_holder_until_it_runs_out() -> None:
    c = holding(lease_expires_s=10.0)
    assert c.holds("cred-1", 10.0)
    assert not c.holds("cred-2", 5.0)
    assert not c.holds("cred-1", 10.001)
    assert c.lease_lost(10.001)
    assert not c.lease_lost(10.0)
    c.renew(1.5, now_s=20.0)
    assert c.lease_expires_s == 21.5
    assert c.holds("cred-1", 21.0)


def test_a_heartbeat_is_due_once_per_period() -> None:
    c = holding(last_heartbeat_s=0.0)
    assert not c.heartbeat_due(0.1, now_s=0.08)
    assert c.heartbeat_due(0.1, now_s=0.095)  # a little early rather than late


def test_the_view_of_the_holding_session() -> None:
    c = holding(lease_expires_s=-1.0)
    v = c.view()
    assert (v.session_id, v.state, v.holder_user) == (c.session_id, c.state, c.holder_user)
    assert v.lease_remaining_s == 0.0  # never negative


def test_every_interruption_either_stops_or_aborts_and_abort_is_for_what_cannot_resume() -> None:
    from backend.app.sessions.state import STOP_OR_ABORT, Interruption, Outcome

    assert set(STOP_OR_ABORT) == set(Interruption)
    stops = {i for i, o in STOP_OR_ABORT.items() if o is Outcome.STOP}
    assert stops == {Interruption.ESTOP, Interruption.FAULT, Interruption.SAFE_STATE}


def test_the_latched_codes_say_which_interruption_it_was() -> None:
    from backend.app.robot import FaultCode
    from backend.app.sessions.state import Interruption, interruption_of

    assert interruption_of({FaultCode.ESTOP, FaultCode.FORCE_LIMIT}) is Interruption.ESTOP
    assert interruption_of({FaultCode.MOTOR_ERROR}) is Interruption.FAULT
    assert interruption_of({FaultCode.ESTOP, FaultCode.HEARTBEAT_LOST}) is (
        Interruption.HEARTBEAT_LOST
    )
    assert interruption_of(set()) is Interruption.SAFE_STATE


def test_the_way_back_from_a_stop_through_the_table() -> None:
    for way in (("recover", "arm", "resume"), ("calibrate", "arm", "resume")):
        state = S.STOPPED
        for action in way:
            state = check_transition(action, state)
        assert state is S.RUNNING
    for action in ("arm", "start", "resume", "pause"):
        with pytest.raises(SessionConflictError):
            check_transition(action, S.STOPPED)
    assert check_transition("end", S.STOPPED) is S.ENDED


def test_calibration_is_revoked_by_the_faults_that_put_the_joints_zero_in_doubt() -> None:
    from backend.app.robot import FaultCode
    from backend.app.sessions.state import REVOKES_CALIBRATION

    assert {FaultCode.MISSED_REPLIES, FaultCode.BUS_OFF, FaultCode.MOTOR_ERROR} <= (
        REVOKES_CALIBRATION
    )
    assert not {FaultCode.ESTOP, FaultCode.FORCE_LIMIT, FaultCode.LOOP_OVERRUN} & (
        REVOKES_CALIBRATION
    )
