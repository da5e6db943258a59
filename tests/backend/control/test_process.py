"""Through the real spawned control process and its IPC: calibrate, arm, hybrid stiffness under
a push, e-stop, black box."""

from __future__ import annotations

import math
import os
import time

import numpy as np

from backend.control import BLACKBOX_DTYPE, ControlClient, FaultCode
from backend.control import messages as m
from hardware.arm import DEFAULT_GEOMETRY, forward_kinematics
from tests.backend.control.helpers import TOKEN, Heartbeats, arm_and_hold, sim_config, wait
from tests.backend.control.test_faults import hybrid_prescription


def test_spawned_process_end_to_end() -> None:
    config = sim_config(auto_confirm_calibration=False)
    client = ControlClient(config).start()
    beats = Heartbeats(client)
    try:
        wait(client, lambda s: s.lease_held, 20.0)
        client.send(m.ConfirmCalibration(session_token=TOKEN))
        wait(client, lambda s: s.calibrated)
        arm_and_hold(client)
        client.send(
            m.SetPrescription(session_token=TOKEN, prescription=hybrid_prescription(1500.0))
        )
        wait(client, lambda s: s.mode.value == "stiffness_hybrid" and s.ramp_progress >= 1.0)
        f = np.array([20.0, -10.0])
        client.send(m.SetExternalForce(f_on_arm_n=(float(f[0]), float(f[1]))))
        p0 = forward_kinematics(DEFAULT_GEOMETRY, np.radians([30.0, 30.0]))
        expected = f / 1500.0

        def settled(s: m.StateSnapshot) -> bool:
            d = np.asarray(s.p_m) - p0
            return bool(np.linalg.norm(d - expected) < 0.03 * np.linalg.norm(expected)) and (
                math.hypot(*s.pd_m_per_s) < 0.01  # the 12-bit velocity quantum is 24 mrad/s
            )

        s = wait(client, settled, 30.0)
        # The sensor reads the arm's force on the hand: -f (within its noise).
        assert np.allclose(s.force_n, -f, atol=0.5)
        t_stop = time.monotonic()
        client.send(m.EStop(source="test"))
        s = wait(client, lambda s: any(x.code is FaultCode.ESTOP for x in s.latched_faults))
        assert not s.armed
        batches: list[np.ndarray] = []
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline:  # under load the batches may lag: wait for them
            batches.extend(client.drain_blackbox())
            if batches and np.sum(np.concatenate(batches)["t_monotonic_s"] > t_stop + 0.1) > 10:
                break
            time.sleep(0.05)
        rows = np.concatenate(batches)
        assert rows.dtype == BLACKBOX_DTYPE
        assert np.all(np.diff(rows["cycle"].astype(np.int64)) == 1)  # nothing lost
        after = rows[rows["t_monotonic_s"] > t_stop + 0.1]
        assert len(after) > 10
        assert np.all(after["kp_nm_per_rad"] == 0)
        assert np.all(after["tau_ff_nm"] == 0)
        assert not after["armed"].any()
        events = client.drain_events()
        assert any(e.kind is m.EventKind.FAULT and e.fault is FaultCode.ESTOP for e in events)
        assert s.stats.cycles > 0
    finally:
        beats.stop()
        client.stop()
    assert not client.alive


def test_spawned_process_asks_for_real_time_priority_and_says_what_it_got() -> None:
    config = sim_config()
    client = ControlClient(config).start()
    try:
        deadline = time.monotonic() + 20.0
        started: list[str] = []
        while not started and time.monotonic() < deadline:
            started = [e.message for e in client.drain_events() if e.kind is m.EventKind.STARTED]
            time.sleep(0.05)
        assert started, "no start event"
        if os.geteuid() == 0:  # root (CI): granted
            assert "real-time priority SCHED_FIFO 40" in started[0], started[0]
        else:  # refused without CAP_SYS_NICE / RLIMIT_RTPRIO, and the event says so
            assert "SCHED_FIFO 40" in started[0] or "real-time priority refused" in started[0]
    finally:
        client.stop()


def test_scheduling_requests_that_cannot_be_granted_are_reported_not_raised() -> None:
    from backend.control.config import LoopConfig
    from backend.control.loop import apply_scheduling

    before = os.sched_getaffinity(0)
    try:
        granted = apply_scheduling(LoopConfig(cpu_affinity=(4096,), realtime_priority=None))
    finally:
        os.sched_setaffinity(0, before)
    words = granted.words
    assert granted.refused
    assert "CPU affinity (4096,) refused" in words
    assert "normal scheduling" in words


def test_the_e_stop_flag_stops_the_arm_without_the_command_queue() -> None:
    """``send(EStop)`` also sets a shared flag the loop checks every cycle: an e-stop never
    waits behind the queue (here only the flag is set, as if the queued command were late)."""
    from tests.backend.control.helpers import running

    with running(sim_config()) as (client, monitor, _beats):
        arm_and_hold(client)
        channels = client._channels
        assert channels is not None
        assert channels.estop is not None
        t0 = time.monotonic()
        channels.estop.set()
        s = wait(client, lambda s: any(f.code is FaultCode.ESTOP for f in s.latched_faults))
        assert not s.armed
        (fault,) = [f for f in s.latched_faults if f.code is FaultCode.ESTOP]
        assert fault.message == "e-stop from a client (its command still queued)"
        # consumed: a later RECOVER + ARM is not undone by the same e-stop
        client.send(m.Recover(session_token=TOKEN))
        wait(client, lambda s: not s.latched_faults)
        again = arm_and_hold(client)
        assert again.armed
        assert not any(f.code is FaultCode.ESTOP for f in again.latched_faults)
        zero = [c for c in monitor.commands(t0) if c.command and c.command.kp_nm_per_rad == 0.0]
        assert zero  # the safe state reached the bus


def test_the_e_stop_gate_s_flag_names_the_gate_and_a_new_loop_ignores_old_stops() -> None:
    """The gate's side of the flag stops the arm with the gate as its source (no command
    follows); e-stops counted before a loop started are not an e-stop for it (it starts safe)."""
    from backend.control.estop_flag import EStopFlag, Stopper
    from tests.backend.control.helpers import running

    flag = EStopFlag()
    flag.writer(Stopper.GATE).set()  # before the loop runs: no effect on it
    with running(sim_config(), estop_flag=flag) as (client, _monitor, _beats):
        arm_and_hold(client)
        flag.writer(Stopper.GATE).set()
        s = wait(client, lambda s: any(f.code is FaultCode.ESTOP for f in s.latched_faults))
        assert not s.armed
        (fault,) = [f for f in s.latched_faults if f.code is FaultCode.ESTOP]
        assert fault.message == f"e-stop from {m.ESTOP_GATE_SOURCE}"


def test_the_flag_has_no_lock_to_leave_held() -> None:
    """Each writer only adds to its own counter; the reader sees who set it since its last
    read, once."""
    from backend.control.estop_flag import EStopFlag, Stopper

    flag = EStopFlag()
    flag.start_reading()
    assert flag.take() == ()
    flag.writer(Stopper.GATE).set()
    flag.set(Stopper.SERVICE)
    assert set(flag.take()) == {Stopper.GATE, Stopper.SERVICE}
    assert flag.take() == ()
