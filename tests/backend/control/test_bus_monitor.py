"""A bus monitor decodes every frame of a live loop while hypothesis throws prescriptions,
limits, pushes and commands at it (NaN, inf, huge included): no frame leaves the limits."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from backend.control import ControlClient, PatientLimits, Prescription
from backend.control import messages as m
from backend.stiffness import Method
from tests.backend.control.helpers import TOKEN, BusMonitor, running, sim_config, wait

wild = st.one_of(
    st.floats(-1e3, 1e3),
    st.floats(0.0, 600.0),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -0.0]),
)
angle = st.one_of(st.floats(-0.3, 1.4), wild)
pairs = st.tuples(wild, wild)
prescriptions = st.builds(
    Prescription,
    q0_rad=st.tuples(angle, angle),
    k_n_per_m=st.tuples(st.tuples(wild, wild), st.tuples(wild, wild)),
    method=st.sampled_from(list(Method)),
    kp_nm_per_rad=st.tuples(st.one_of(st.floats(0, 200), wild), st.one_of(st.floats(0, 200), wild)),
    kd_nms_per_rad=st.tuples(st.one_of(st.floats(0, 3), wild), st.one_of(st.floats(0, 3), wild)),
    d_m=pairs,
)
pushes = st.tuples(st.floats(-120, 120), st.floats(-120, 120))
limits = st.builds(
    PatientLimits,
    tau_max_nm=st.one_of(st.none(), pairs),
    force_max_n=st.one_of(st.none(), wild),
)
extra = st.sampled_from(["none", "hold", "disarm", "estop", "limits"])


@pytest.fixture(scope="module")
def live() -> Iterator[tuple[ControlClient, BusMonitor]]:
    with running(sim_config()) as (client, monitor, _):
        yield client, monitor


def ensure_armed(client: ControlClient) -> None:
    """Recover, put the arm back at (30°, 30°) at rest, undo the fuzzed patient limits, and
    arm (retried: under load a snapshot may lag a cycle's worth of commands). Without the
    reset, a fuzzed force limit below the sensor's noise (seen: 2.6e-59 N) stays set and every
    later example fails to arm."""
    home = (math.radians(30), math.radians(30))
    for _ in range(5):
        s = client.latest_state()
        if s is not None and s.armed:
            return
        client.send(m.SetExternalForce(f_on_arm_n=(0.0, 0.0)))
        client.send(m.Recover(session_token=TOKEN))
        wait(client, lambda s: not s.latched_faults and not s.motors_enabled)
        client.send(m.SetLimits(session_token=TOKEN, limits=PatientLimits()))
        wait(client, lambda s: s.limits == client.config.limits)
        client.send(m.InjectFault(reset_pose_rad=home))
        wait(client, lambda s: max(abs(a - b) for a, b in zip(s.q_rad, home, strict=True)) < 0.01)
        client.send(m.Arm(session_token=TOKEN))
        try:
            wait(client, lambda s: s.armed, 3.0)
        except TimeoutError:
            continue
    raise AssertionError("could not re-arm")


@settings(
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(p=prescriptions, push=pushes, lim=limits, then=extra)
def test_no_frame_outside_the_limits(
    live: tuple[ControlClient, BusMonitor],
    p: Prescription,
    push: tuple[float, float],
    lim: PatientLimits,
    then: str,
) -> None:
    client, monitor = live
    wait(client, lambda s: s.lease_held)
    ensure_armed(client)
    client.send(m.SetPrescription(session_token=TOKEN, prescription=p))
    client.send(m.SetExternalForce(f_on_arm_n=push))
    if then == "hold":
        client.send(m.Hold(session_token=TOKEN))
    elif then == "disarm":
        client.send(m.Disarm(session_token=TOKEN))
    elif then == "estop":
        client.send(m.EStop(source="fuzz"))
    elif then == "limits":
        client.send(m.SetLimits(session_token=TOKEN, limits=lim))
    time.sleep(0.06)
    # Patient limits only ever tighten: the clinic's bound every frame.
    assert monitor.violations(client.config.limits) == []


def test_monitor_saw_the_fuzzing(live: tuple[ControlClient, BusMonitor]) -> None:
    client, monitor = live
    cmds = monitor.commands()
    assert len(cmds) > 500
    assert any(c.command and c.command.kp_nm_per_rad > 1.0 for c in cmds)  # some ran
    assert monitor.violations(client.config.limits) == []
