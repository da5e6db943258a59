"""Supervisor and controllers as pure logic (no bus): rules 1-9 step by step."""

from __future__ import annotations

import math
from typing import Any, TypeVar

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.control import (
    Action,
    ArmState,
    ControlConfig,
    ControllerConfig,
    ControlMode,
    FaultCode,
    ForceSource,
    JointCommand,
    LimitsError,
    ModeManager,
    PatientLimits,
    SafeStateKind,
    SafetyLimits,
    Supervisor,
    SupervisorConfig,
)
from backend.control import messages as m
from backend.control.controllers import blend
from backend.control.supervisor import CycleTiming, Decision
from tests.backend.control.test_faults import hybrid_prescription

C = TypeVar("C", bound=m.Command)
Q = (math.radians(30.0), math.radians(30.0))
OK = CycleTiming(overran=False, gap_s=0.002)


def state(q: tuple[float, float] = Q, t: float = 0.0) -> ArmState:
    return ArmState(
        t,
        q,
        (0.0, 0.0),
        (0.0, 0.0),
        (0.1, 0.3),
        (0.0, 0.0),
        (0.0, 0.0),
        ForceSource.SENSOR,
        True,
        True,
    )


class Rig:
    def __init__(self, **sup: object) -> None:
        cfg = ControlConfig(
            supervisor=SupervisorConfig(auto_confirm_calibration=True, **sup),  # type: ignore[arg-type]
            controller=ControllerConfig(ramp_s=0.1),
        )
        self.events: list[m.Event] = []
        self.modes = ModeManager(cfg.geometry, cfg.controller)
        self.sup = Supervisor(cfg, self.modes, simulated=True, emit=self.events.append)
        self.t = 100.0

    def step(
        self, *cmds: m.Command, timing: CycleTiming = OK, s: ArmState | None = None
    ) -> Decision:
        self.t += 0.002
        return self.sup.step(s or state(t=self.t), (), list(cmds), timing, self.t)

    def cmd(self, cls: type[C], **kw: Any) -> C:
        return cls(session_token="tok", issued_monotonic_s=self.t, **kw)

    def armed(self) -> None:
        self.step(self.cmd(m.Heartbeat))
        d = self.step(self.cmd(m.Arm))
        assert d.action is Action.ENABLE
        assert self.sup.armed
        for _ in range(60):
            self.step(self.cmd(m.Heartbeat))


def test_start_up_is_disarmed_zero_command() -> None:
    r = Rig()
    for _ in range(10):
        d = r.step()
        assert d.action is Action.COMMAND
        assert d.command.is_zero_gain()
    assert not r.sup.armed
    assert not r.sup.motors_enabled


def test_arm_needs_the_lease_and_ramps_hold_from_zero() -> None:
    r = Rig()
    r.step(r.cmd(m.Arm))
    assert not r.sup.armed
    r.step(r.cmd(m.Heartbeat))
    d = r.step(m.Arm(session_token="other", issued_monotonic_s=r.t))
    assert not r.sup.armed
    d = r.step(r.cmd(m.Arm))
    assert d.action is Action.ENABLE
    d = r.step()
    assert d.command.kp_nm_per_rad[0] < 1.0  # the ramp starts at zero
    for _ in range(60):
        d = r.step(r.cmd(m.Heartbeat))
    assert r.modes.mode is ControlMode.HOLD
    assert d.command.kp_nm_per_rad == (20.0, 15.0)


def test_a_released_lease_is_free_at_once_and_release_disarms_first() -> None:
    """The session gives the lease back: the next session's heartbeat takes it in the next
    cycle (no watchdog wait); a release while armed goes safe; calibration stays; a release
    by a token that does not hold the lease changes nothing and is no error."""
    r = Rig()
    r.armed()
    r.step(m.ReleaseLease(session_token="other", issued_monotonic_s=r.t))
    assert r.sup.armed
    assert r.sup.lease_token == "tok"
    d = r.step(r.cmd(m.ReleaseLease))
    assert d.action is Action.SAFE_STATE
    assert not r.sup.armed
    assert r.sup.lease_token is None
    assert r.sup.calibrated
    assert not r.sup.latched
    kinds = [e.kind for e in r.events[-2:]]
    assert kinds == [m.EventKind.DISARMED, m.EventKind.LEASE_RELEASED], r.events[-2:]
    r.step(m.Heartbeat(session_token="next", issued_monotonic_s=r.t))
    assert r.sup.lease_token == "next"
    before = len(r.events)
    r.step(r.cmd(m.ReleaseLease))  # the old token again: nothing, no refusal
    assert r.sup.lease_token == "next"
    assert all(e.kind is not m.EventKind.COMMAND_REJECTED for e in r.events[before:])


def test_a_lease_given_back_with_an_estop_or_after_it_is_never_discarded() -> None:
    r = Rig()
    r.armed()
    old = r.cmd(m.ReleaseLease)  # issued before the stop
    r.step(m.EStop(source="key"), r.cmd(m.ReleaseLease))
    assert r.sup.lease_token is None
    r.step(m.Heartbeat(session_token="next", issued_monotonic_s=r.t))
    assert r.sup.lease_token == "next"
    r2 = Rig()
    r2.armed()
    r2.step(m.EStop(source="key"))
    r2.step(old)  # issued before the latest stop: still handled
    assert r2.sup.lease_token is None


@pytest.mark.parametrize(
    ("qd", "arms"),
    [((0.1, -0.3), True), ((0.0, 0.5), False), ((-0.4, 0.0), False), ((math.nan, 0.0), False)],
)
def test_arming_a_moving_arm_is_refused_with_its_speed(qd: tuple[float, float], arms: bool) -> None:
    """HOLD would catch a moving arm at once: arming waits until it is (nearly) at rest."""
    r = Rig()
    r.step(r.cmd(m.Heartbeat))
    s = ArmState(
        r.t, Q, qd, (0.0, 0.0), (0.1, 0.3), (0.0, 0.0), (0.0, 0.0), ForceSource.SENSOR, True, True
    )
    r.step(r.cmd(m.Arm), s=s)
    assert r.sup.armed is arms
    rejected = [e for e in r.events if e.kind is m.EventKind.COMMAND_REJECTED]
    if arms:
        assert rejected == []
    else:
        assert rejected[-1].refusal is m.Refusal.ARM_MOVING
        assert "the arm is moving" in rejected[-1].message
        assert "at most 20 deg/s to arm" in rejected[-1].message


def test_estop_acts_in_the_same_cycle_and_discards_queued_commands() -> None:
    r = Rig()
    r.armed()
    old_arm = r.cmd(m.Arm)
    d = r.step(r.cmd(m.SetPrescription, prescription=hybrid_prescription()), m.EStop(source="key"))
    assert d.action is Action.SAFE_STATE
    assert not r.sup.armed
    assert [f.code for f in r.sup.latched] == [FaultCode.ESTOP]
    r.step(r.cmd(m.Recover))  # issued now: accepted
    assert not r.sup.latched
    r.step(old_arm)  # issued before the stop: discarded
    assert not r.sup.armed
    assert any(e.kind is m.EventKind.COMMANDS_DISCARDED for e in r.events)


def test_an_estop_made_from_the_flag_is_named_when_its_queued_command_arrives() -> None:
    """The loop stops on the shared flag before the queued EStop is in (its source unknown
    then); when the command arrives, the latched fault and one more event name the source."""
    r = Rig()
    r.armed()
    d = r.step(m.EStop(source=m.ESTOP_FLAG_SOURCE))
    assert d.action is Action.SAFE_STATE
    assert not r.sup.armed
    assert [f.message for f in r.sup.latched] == [f"e-stop from {m.ESTOP_FLAG_SOURCE}"]
    r.step(m.EStop(source="service: res_estop"))
    assert [f.message for f in r.sup.latched] == ["e-stop from service: res_estop"]
    r.step(m.EStop(source="service: someone else"))  # latched already: no event, no rename
    faults = [e.message for e in r.events if e.kind is m.EventKind.FAULT]
    assert faults == [
        f"e-stop from {m.ESTOP_FLAG_SOURCE}",
        "e-stop from service: res_estop (its command came after the shared flag had stopped "
        "the arm)",
    ]
    assert [f.message for f in r.sup.latched] == ["e-stop from service: res_estop"]


def test_an_estop_whose_flag_and_command_come_in_one_cycle_names_its_source_once() -> None:
    r = Rig()
    r.armed()
    r.step(m.EStop(source=m.ESTOP_FLAG_SOURCE), m.EStop(source="key"))
    assert [f.message for f in r.sup.latched] == ["e-stop from key"]
    assert [e.message for e in r.events if e.kind is m.EventKind.FAULT] == ["e-stop from key"]


def test_heartbeat_loss_faults_while_armed() -> None:
    r = Rig(heartbeat_timeout_s=0.05)
    r.armed()
    for _ in range(40):
        d = r.step()
        if d.action is Action.SAFE_STATE:
            break
    assert FaultCode.HEARTBEAT_LOST in [f.code for f in r.sup.latched]


@pytest.mark.parametrize(
    "timing", [CycleTiming(overran=False, gap_s=0.5), CycleTiming(overran=True, gap_s=0.003)]
)
def test_loop_overruns_latch(timing: CycleTiming) -> None:
    r = Rig(max_consecutive_overruns=5)
    r.armed()
    for _ in range(6):
        r.step(r.cmd(m.Heartbeat), timing=timing)
    assert FaultCode.LOOP_OVERRUN in [f.code for f in r.sup.latched]


def test_damped_safe_state_option() -> None:
    r = Rig(safe_state=SafeStateKind.DAMPED)
    r.armed()
    d = r.step(m.EStop())
    assert d.action is Action.COMMAND
    assert d.command.kp_nm_per_rad == (0.0, 0.0)
    assert d.command.kd_nms_per_rad == r.sup._sup.damped_kd_nms_per_rad
    d = r.step(r.cmd(m.Recover))
    assert d.action is Action.SAFE_STATE  # acknowledging goes limp and leaves motor mode


def test_state_limits_fault_while_armed() -> None:
    r = Rig()
    r.armed()
    d = r.step(r.cmd(m.Heartbeat), s=state(q=(math.radians(95.0), Q[1]), t=r.t))
    assert d.action is Action.SAFE_STATE
    assert r.sup.latched[0].code is FaultCode.JOINT_LIMIT


def test_patient_limits_only_tighten() -> None:
    clinic = SafetyLimits()
    tight = clinic.tightened(PatientLimits(tau_max_nm=(5.0, 5.0), force_max_n=30.0))
    assert tight.tau_max_nm == (5.0, 5.0)
    assert tight.force_max_n == 30.0
    with pytest.raises(LimitsError):
        clinic.tightened(PatientLimits(kp_max_nm_per_rad=(600.0, 100.0)))
    r = Rig()
    r.step(r.cmd(m.Heartbeat))
    r.step(r.cmd(m.SetLimits, limits=PatientLimits(force_max_n=1e9)))
    assert r.sup.limits == clinic
    assert any(e.kind is m.EventKind.COMMAND_REJECTED for e in r.events)


finite_or_not = st.one_of(
    st.floats(-1e3, 1e3), st.floats(allow_nan=True, allow_infinity=True), st.just(1e300)
)
pair = st.tuples(finite_or_not, finite_or_not)


@settings(max_examples=150, deadline=None)
@given(a=pair, b=pair, c=pair, d=pair, e=pair)
def test_no_bad_command_is_ever_decided(a, b, c, d, e) -> None:  # type: ignore[no-untyped-def]
    """Whatever the controller produces, the supervisor never lets it out unchecked."""
    r = Rig()
    r.armed()
    bad = JointCommand(a, b, c, d, e)
    r.modes.command = lambda state, now_s: bad  # type: ignore[method-assign]
    dec = r.step(r.cmd(m.Heartbeat))
    lim = r.sup.limits
    if dec.action is Action.COMMAND:
        out = dec.command
        assert out.is_finite()
        tau = out.torque_nm(Q, (0.0, 0.0))
        for i in (0, 1):
            assert 0 <= out.kp_nm_per_rad[i] <= lim.kp_max_nm_per_rad[i]
            assert 0 <= out.kd_nms_per_rad[i] <= lim.kd_max_nms_per_rad[i]
            assert abs(tau[i]) <= lim.tau_max_nm[i]
    else:
        assert dec.action is Action.SAFE_STATE
        assert r.sup.latched


@settings(max_examples=200, deadline=None)
@given(
    ka=st.tuples(st.floats(0, 500), st.floats(0, 500)),
    kb=st.tuples(st.floats(0, 500), st.floats(0, 500)),
    qa=st.tuples(st.floats(-1, 2), st.floats(-1, 2)),
    qb=st.tuples(st.floats(-1, 2), st.floats(-1, 2)),
    ff=st.tuples(st.floats(-20, 20), st.floats(-20, 20)),
    s=st.floats(0, 1),
    q=st.tuples(st.floats(-1, 2), st.floats(-1, 2)),
)
def test_blend_is_the_convex_combination_of_torques(ka, kb, qa, qb, ff, s, q) -> None:  # type: ignore[no-untyped-def]
    a = JointCommand(q_des_rad=qa, kp_nm_per_rad=ka, kd_nms_per_rad=(0.5, 0.2), tau_ff_nm=ff)
    b = JointCommand(q_des_rad=qb, kp_nm_per_rad=kb, kd_nms_per_rad=(0.1, 0.3))
    got = blend(a, b, s).torque_nm(q, (0.3, -0.2))
    ta, tb = a.torque_nm(q, (0.3, -0.2)), b.torque_nm(q, (0.3, -0.2))
    for i in (0, 1):
        assert got[i] == pytest.approx((1 - s) * ta[i] + s * tb[i], abs=1e-6)


def test_mode_switch_ramps_from_zero_and_gain_change_from_old_law() -> None:
    r = Rig()
    r.armed()
    r.step(r.cmd(m.SetPrescription, prescription=hybrid_prescription(1000.0)))
    d = r.step()
    assert d.command.kp_nm_per_rad[0] < 5.0  # HOLD is not carried over: ramp from zero
    for _ in range(60):
        d = r.step(r.cmd(m.Heartbeat))
    kp_old = d.command.kp_nm_per_rad
    r.step(r.cmd(m.SetPrescription, prescription=hybrid_prescription(2000.0)))
    d = r.step()
    assert d.command.kp_nm_per_rad[0] == pytest.approx(kp_old[0], rel=0.05)  # from the old law
    for _ in range(60):
        d = r.step(r.cmd(m.Heartbeat))
    assert d.command.kp_nm_per_rad[0] == pytest.approx(2 * kp_old[0], rel=1e-6)


def test_every_answer_carries_its_commands_id_and_a_refusal_its_reason() -> None:
    """Acknowledgements and refusals name the command they answer (its id) and, refused, why
    (an enum): the service matches these, never the message."""
    r = Rig()
    hb = r.cmd(m.Heartbeat)
    r.step(hb)
    (acquired,) = [e for e in r.events if e.kind is m.EventKind.LEASE_ACQUIRED]
    assert acquired.command_id == hb.command_id
    assert acquired.refusal is None
    stranger = m.Arm(session_token="other", issued_monotonic_s=r.t)
    arm = r.cmd(m.Arm)
    r.step(stranger, arm)
    rejected = [e for e in r.events if e.kind is m.EventKind.COMMAND_REJECTED]
    assert [(e.command_id, e.refusal) for e in rejected] == [
        (stranger.command_id, m.Refusal.NO_LEASE)
    ]
    assert rejected[0].message == "Arm: the session does not hold the control lease"
    (armed,) = [e for e in r.events if e.kind is m.EventKind.ARMED]
    assert armed.command_id == arm.command_id
    again = r.cmd(m.Arm)
    r.step(again)
    last = r.events[-1]
    assert (last.kind, last.command_id, last.refusal) == (
        m.EventKind.COMMAND_REJECTED,
        again.command_id,
        m.Refusal.ALREADY_ARMED,
    )
    hold = r.cmd(m.Hold)
    r.step(hold)
    assert (r.events[-1].kind, r.events[-1].command_id) == (m.EventKind.MODE, hold.command_id)
    # an event no command caused carries none
    r.step(timing=CycleTiming(overran=False, gap_s=10.0))
    fault = [e for e in r.events if e.kind is m.EventKind.FAULT][-1]
    assert fault.fault is FaultCode.LOOP_OVERRUN
    assert fault.command_id is None


def test_command_ids_are_unique() -> None:
    ids = {m.Heartbeat().command_id for _ in range(1000)}
    assert len(ids) == 1000


def test_an_estop_answers_with_the_named_commands_id() -> None:
    r = Rig()
    r.armed()
    flag = m.EStop(source=m.ESTOP_FLAG_SOURCE)
    r.step(flag)
    first = [e for e in r.events if e.kind is m.EventKind.FAULT]
    assert [(e.fault, e.command_id) for e in first] == [(FaultCode.ESTOP, flag.command_id)]
    named = m.EStop(source="service: res_estop")
    r.step(named)
    last = [e for e in r.events if e.kind is m.EventKind.FAULT][-1]
    assert (last.fault, last.command_id) == (FaultCode.ESTOP, named.command_id)


def test_exercise_events_say_what_happened_and_which_command_they_answer() -> None:
    from tests.backend.control.test_exercise import reach

    r = Rig()
    r.armed()
    r.step(r.cmd(m.SetPrescription, prescription=hybrid_prescription()))
    for _ in range(2000):  # the glide to the reference point (the hand stays where it is)
        r.step(r.cmd(m.Heartbeat))
    assert r.modes.mode is ControlMode.STIFFNESS_HYBRID
    start = r.cmd(m.StartExercise, spec=reach(n_targets=1, repetitions=1))
    r.step(start)
    for _ in range(5000):
        r.step(r.cmd(m.Heartbeat))
    stop = r.cmd(m.StopExercise)
    r.step(stop)
    ex = [e for e in r.events if e.kind is m.EventKind.EXERCISE]
    assert [e.exercise for e in ex] == [
        m.ExercisePhase.STARTED,
        m.ExercisePhase.TARGET,
        m.ExercisePhase.TRIAL_ENDED,
        m.ExercisePhase.ASSISTANCE_ADAPTED,
        m.ExercisePhase.TARGET,
        m.ExercisePhase.TRIAL_ENDED,
        m.ExercisePhase.ASSISTANCE_ADAPTED,
        m.ExercisePhase.FINISHED,
        m.ExercisePhase.STOPPED,
    ]
    assert ex[0].command_id == start.command_id
    assert ex[-1].command_id == stop.command_id
    assert all(e.command_id is None for e in ex[1:-1])  # the runner's own, no command's
    assert [e.exercise.ends for e in ex if e.exercise] == [False] * 7 + [True, True]
    again = r.cmd(m.StopExercise)  # the glide back is no exercise of the patient's
    r.step(again)
    answers = [e for e in r.events if e.command_id == again.command_id]
    assert [(e.kind, e.refusal) for e in answers] == [
        (m.EventKind.COMMAND_REJECTED, m.Refusal.NO_EXERCISE)
    ]
