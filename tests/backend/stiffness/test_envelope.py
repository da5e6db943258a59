"""Feasibility over the envelope: a prescription the mapper calls feasible, pushed anywhere
within its envelope on the simulated rig (the real driver, codec, firmware twins and plant)
under the control process's own supervisor, never trips a run-time limit."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from backend.control.arm import JointCommand
from backend.control.config import (
    ControlConfig,
    ControllerConfig,
    SafetyLimits,
    SupervisorConfig,
)
from backend.control.controllers import ModeManager, Prescription
from backend.control.estimator import estimate_state
from backend.control.messages import Arm, Command, Event, Heartbeat, SetPrescription
from backend.control.supervisor import Action, CycleTiming, Supervisor
from backend.stiffness import (
    AK70_10,
    ClinicCaps,
    LimitKind,
    Method,
    map_stiffness,
    stiffness_from_ellipse,
)
from backend.stiffness.envelope import EnvelopeShape
from backend.stiffness.runtime_limits import RuntimeLimits
from backend.validation.presets import SimPreset, sim_rig_config
from backend.validation.rig import SimRig
from hardware.arm import DEFAULT_GEOMETRY as G
from hardware.arm import singularity_margin_rad

PERIOD_S = 0.002
PUSH_SPEED_M_PER_S = 0.1
TOKEN = "therapist"


def _safety_limits(r: RuntimeLimits) -> SafetyLimits:
    """The control process's limits for these values (as the service builds them)."""
    return SafetyLimits(
        tau_max_nm=r.tau_max_nm,
        kp_max_nm_per_rad=r.kp_max_nm_per_rad,
        kd_max_nms_per_rad=r.kd_max_nms_per_rad,
        q_min_rad=r.q_min_rad,
        q_max_rad=r.q_max_rad,
        endpoint_speed_max_m_per_s=r.endpoint_speed_max_m_per_s,
        force_max_n=r.force_max_n,
    )


def _push_on_rig(
    p: Prescription, limits: SafetyLimits, u: tuple[float, float], s_m: float
) -> list[Event]:
    """Arm, run the prescription, push the endpoint s_m along u and hold: the events."""
    rig = SimRig(sim_rig_config(SimPreset.IDEAL))
    events: list[Event] = []
    config = ControlConfig(
        geometry=G,
        limits=limits,
        supervisor=SupervisorConfig(auto_confirm_calibration=True, heartbeat_timeout_s=5.0),
        controller=ControllerConfig(ramp_s=0.05),
    )
    modes = ModeManager(G, config.controller)
    sup = Supervisor(config, modes, simulated=True, emit=events.append)
    try:
        rig.prepare(p.q0_rad, u)
        rig.actuator.set_speed(PUSH_SPEED_M_PER_S)
        reading = rig.arm.cycle(JointCommand.zero())

        def run(duration_s: float, commands: list[Command] | None = None) -> None:
            nonlocal reading
            for n in range(round(duration_s / PERIOD_S)):
                now = rig.now_s()
                cmds: list[Command] = [Heartbeat(session_token=TOKEN, issued_monotonic_s=now)]
                if n == 0 and commands:
                    cmds += commands
                state = estimate_state(G, reading)
                d = sup.step(state, reading.faults, cmds, CycleTiming(False, PERIOD_S), now)
                if d.action is Action.ENABLE:
                    reading = rig.arm.enable()
                elif d.action is Action.SAFE_STATE:
                    reading = rig.arm.safe_state()
                else:
                    reading = rig.arm.cycle(d.command)
                rig.wait_next_cycle(PERIOD_S)

        run(0.02)
        run(0.1, [Arm(session_token=TOKEN, issued_monotonic_s=rig.now_s())])
        run(
            0.15,
            [SetPrescription(session_token=TOKEN, issued_monotonic_s=rig.now_s(), prescription=p)],
        )
        assert sup.armed, [e.message for e in events]
        assert modes.prescription == p, [e.message for e in events]
        rig.actuator.move_to(s_m)
        while rig.actuator.moving:
            run(0.02)
        run(0.1)
        assert sup.armed, [e.message for e in events]
    finally:
        rig.close()
    return events


@st.composite
def prescriptions(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, Method, np.ndarray]:
    lo, hi = np.degrees(G.q_min_rad), np.degrees(G.q_max_rad)
    q0 = np.radians([draw(st.floats(lo[0] + 5, hi[0] - 5)), draw(st.floats(lo[1] + 5, hi[1] - 5))])
    if draw(st.booleans()):
        k = np.eye(2) * draw(st.floats(300.0, 4000.0))
    else:
        k = stiffness_from_ellipse(
            draw(st.floats(1000.0, 4000.0)),
            draw(st.floats(200.0, 1000.0)),
            draw(st.floats(-math.pi / 2, math.pi / 2)),
        )
    method = draw(st.sampled_from(list(Method)))
    a = draw(st.floats(0.0, 2 * math.pi))
    d = 0.03 * np.array([math.cos(a), math.sin(a)])
    return q0, k, method, d


@settings(
    max_examples=15,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.filter_too_much, HealthCheck.too_slow],
)
@given(
    prescriptions(),
    st.floats(0.0, 2 * math.pi),
    st.floats(0.3, 1.0),
)
def test_feasible_prescriptions_never_trip_a_runtime_limit_within_their_envelope(
    rx: tuple[np.ndarray, np.ndarray, Method, np.ndarray], angle: float, share: float
) -> None:
    q0, k, method, d = rx
    assume(float(singularity_margin_rad(q0)) >= math.radians(12.0))
    try:
        r = map_stiffness(G, q0, k, d, method, push_speed_m_per_s=PUSH_SPEED_M_PER_S)
    except ValueError:
        r = None  # unmappable input: an error, not a verdict
    assume(r is not None and r.feasible)
    assert r is not None
    limits = RuntimeLimits.of(G, (AK70_10, AK70_10), ClinicCaps())
    if EnvelopeShape.default_for(method) is EnvelopeShape.ALL_DIRECTIONS:
        u = (math.cos(angle), math.sin(angle))
    else:
        w = d / np.linalg.norm(d) * (1.0 if angle < math.pi else -1.0)
        u = (float(w[0]), float(w[1]))
    kp, kd = r.k_theta_nm_per_rad, r.kd_nms_per_rad
    p = Prescription(
        q0_rad=(float(q0[0]), float(q0[1])),
        k_n_per_m=((float(k[0, 0]), float(k[0, 1])), (float(k[1, 0]), float(k[1, 1]))),
        method=method,
        kp_nm_per_rad=(float(kp[0]), float(kp[1])),
        kd_nms_per_rad=(float(kd[0]), float(kd[1])),
        d_m=(float(d[0]), float(d[1])),
    )
    event(f"pushed: {method}")
    events = _push_on_rig(p, _safety_limits(limits), u, share * r.envelope_m)
    faults = [e.message for e in events if e.fault is not None]
    assert faults == []


def test_an_infeasible_envelope_does_trip_the_rig() -> None:
    """The negative control of the property: the check and the rig agree the other way too."""
    q0, k = np.radians([0.0, 0.0]), np.eye(2) * 3500.0
    r = map_stiffness(G, q0, k, [0.03, 0.0], Method.HYBRID)
    assert {v.limit for v in r.violations} == {LimitKind.TORQUE, LimitKind.FORCE}
    kp, kd = r.k_theta_nm_per_rad, r.kd_nms_per_rad
    p = Prescription(
        q0_rad=(0.0, 0.0),
        k_n_per_m=((3500.0, 0.0), (0.0, 3500.0)),
        method=Method.HYBRID,
        kp_nm_per_rad=(float(kp[0]), float(kp[1])),
        kd_nms_per_rad=(float(kd[0]), float(kd[1])),
        d_m=(0.03, 0.0),
    )
    limits = _safety_limits(RuntimeLimits.of(G, (AK70_10, AK70_10), ClinicCaps()))
    faults: list[str] = []
    for a in np.radians([0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0]):
        try:
            events = _push_on_rig(p, limits, (math.cos(a), math.sin(a)), 0.03)
        except AssertionError as exc:  # disarmed by a fault during the push
            faults.append(str(exc))
            continue
        faults += [e.message for e in events if e.fault is not None]
    assert any("torque" in f or "force" in f for f in faults), faults


def test_hybrid_feedforward_over_the_limit_is_infeasible_even_when_the_total_is_not() -> None:
    """The issue's case: the feed-forward alone is checked against the run-time torque limit
    (the supervisor faults on |t_ff| > limit even where the total torque is within it)."""
    q0, k = np.radians([10.0, 60.0]), np.eye(2) * 2000.0
    r = map_stiffness(G, q0, k, [0.03, 0.0], Method.HYBRID)
    assert r.feasible
    assert r.envelope is not None
    ff, total = r.envelope.tau_ff_nm, r.envelope.tau_command_nm
    bound = 0.5 * (float(np.max(ff)) + float(np.max(total)))
    assert float(np.max(total)) < bound < float(np.max(ff))
    base = RuntimeLimits.of(G, (AK70_10, AK70_10), ClinicCaps())
    tight = RuntimeLimits(
        tau_max_nm=(bound, bound),
        kp_max_nm_per_rad=base.kp_max_nm_per_rad,
        kd_max_nms_per_rad=base.kd_max_nms_per_rad,
        q_min_rad=base.q_min_rad,
        q_max_rad=base.q_max_rad,
        force_max_n=base.force_max_n,
    )
    r2 = map_stiffness(G, q0, k, [0.03, 0.0], Method.HYBRID, limits=tight)
    ff_v = [v for v in r2.violations if v.limit is LimitKind.FEEDFORWARD_TORQUE]
    assert ff_v
    assert {v.limit for v in r2.violations} == {LimitKind.FEEDFORWARD_TORQUE}
    assert ff_v[0].bound == pytest.approx(bound)
    assert ff_v[0].value > bound
    assert "feed-forward" in ff_v[0].message
