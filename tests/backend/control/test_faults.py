"""Every injected fault ends in the safe state, latched, with an event, and nothing moves until
RECOVER + ARM (through the real loop, driver, virtual bus and firmware twins, in-process)."""

from __future__ import annotations

import math
import time

import pytest

from backend.control import FaultCode, Prescription
from backend.control import messages as m
from backend.stiffness import Method, map_stiffness, stiffness_matrix
from hardware.ak70_10 import SpecialFrame
from hardware.arm import DEFAULT_GEOMETRY
from tests.backend.control.helpers import (
    TOKEN,
    arm_and_hold,
    is_zero_gain,
    running,
    sim_config,
    wait,
)

Q0 = (math.radians(30.0), math.radians(30.0))


def hybrid_prescription(k_n_per_m: float = 1000.0) -> Prescription:
    k = stiffness_matrix(k_n_per_m, k_n_per_m)
    r = map_stiffness(DEFAULT_GEOMETRY, Q0, k, (0.03, 0.0), Method.HYBRID)
    kp, kd = r.k_theta_nm_per_rad, r.kd_nms_per_rad
    return Prescription(
        q0_rad=Q0,
        k_n_per_m=((float(k[0, 0]), float(k[0, 1])), (float(k[1, 0]), float(k[1, 1]))),
        method=Method.HYBRID,
        kp_nm_per_rad=(float(kp[0]), float(kp[1])),
        kd_nms_per_rad=(float(kd[0]), float(kd[1])),
        d_m=(0.03, 0.0),
    )


FAULTS: dict[str, tuple[m.InjectFault | m.EStop | None, FaultCode]] = {
    "missed_replies": (m.InjectFault(joint=0, silent=True), FaultCode.MISSED_REPLIES),
    "motor_error": (m.InjectFault(joint=1, error_code=2), FaultCode.MOTOR_ERROR),
    "over_temperature": (m.InjectFault(joint=0, temperature_c=85.0), FaultCode.OVER_TEMPERATURE),
    "transmit_failure": (m.InjectFault(transmit_failure=True), FaultCode.TRANSMIT_FAILURE),
    "loop_overrun": (m.InjectFault(loop_delay_s=1.0), FaultCode.LOOP_OVERRUN),
    "estop": (m.EStop(source="test"), FaultCode.ESTOP),
    "heartbeat_lost": (None, FaultCode.HEARTBEAT_LOST),
}


@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_latches_safe_state_until_recover_and_rearm(name: str) -> None:
    inject, code = FAULTS[name]
    with running(sim_config()) as (client, monitor, beats):
        arm_and_hold(client)
        client.send(m.SetPrescription(session_token=TOKEN, prescription=hybrid_prescription()))
        wait(client, lambda s: s.prescription is not None and s.ramp_progress >= 1.0)
        t_fault = time.monotonic()
        if inject is None:
            beats.stop()
        else:
            client.send(inject)
        s = wait(client, lambda s: any(f.code is code for f in s.latched_faults))
        assert not s.armed
        s = wait(client, lambda s: s.command.is_zero_gain() and not s.motors_enabled)
        events = client.drain_events()
        assert any(e.kind is m.EventKind.FAULT and e.fault is code for e in events), events
        # Clear the injected cause (the fault stays latched until acknowledged).
        if inject is not None and not isinstance(inject, m.EStop):
            client.send(m.InjectFault(clear=True))
        if inject is None:
            beats = type(beats)(client)
        time.sleep(0.3)
        # The motors got the safe state: zero gains, then exit motor mode.
        t_safe = (
            next(x.t_monotonic_s for x in monitor.specials(SpecialFrame.EXIT_MOTOR_MODE, t_fault))
            if name != "transmit_failure"
            else t_fault + 0.2
        )
        # ARM without RECOVER is refused; nothing moves.
        client.send(m.Arm(session_token=TOKEN))
        time.sleep(0.2)
        s2 = client.latest_state()
        assert s2 is not None
        assert not s2.armed
        assert s2.latched_faults
        assert any(
            e.kind is m.EventKind.COMMAND_REJECTED and "RECOVER" in e.message
            for e in client.drain_events()
        )
        late = monitor.commands(t_safe + 0.05)
        assert late
        assert all(is_zero_gain(c.command) for c in late if c.command)
        assert not monitor.specials(SpecialFrame.ENTER_MOTOR_MODE, t_fault)
        # RECOVER alone does not move the arm either.
        client.send(m.Recover(session_token=TOKEN))
        s = wait(client, lambda s: not s.latched_faults)
        assert not s.armed
        latched = {f.code for f in s2.latched_faults}  # a transmit failure also misses replies
        if latched & m.REVOKES_CALIBRATION:  # the joints' zero is in doubt: re-confirm
            assert not s.calibrated
            client.send(m.ConfirmCalibration(session_token=TOKEN))
        else:  # calibration holds for the power cycle
            assert s.calibrated
        t_rec = time.monotonic()
        time.sleep(0.1)
        assert all(is_zero_gain(c.command) for c in monitor.commands(t_rec) if c.command)
        assert not monitor.specials(SpecialFrame.ENTER_MOTOR_MODE, t_fault)
        # Only ARM moves it again — into HOLD, not the old prescription.
        s = arm_and_hold(client)
        assert s.mode.value == "hold"
        assert s.prescription is None
        assert monitor.specials(SpecialFrame.ENTER_MOTOR_MODE, t_rec)
        assert monitor.violations(client.config.limits) == []


def test_no_motion_at_start_up() -> None:
    with running(sim_config()) as (client, monitor, _):
        wait(client, lambda s: s.lease_held)
        time.sleep(0.5)
        s2 = client.latest_state()
        assert s2 is not None
        assert not s2.armed
        assert not s2.motors_enabled
        assert s2.mode.value == "safe"
        cmds = monitor.commands()
        assert len(cmds) > 10
        assert all(is_zero_gain(c.command) for c in cmds if c.command)
        assert not monitor.specials(SpecialFrame.ENTER_MOTOR_MODE)


def test_calibration_gating_and_lease() -> None:
    config = sim_config(auto_confirm_calibration=False)
    with running(config) as (client, monitor, _):
        s = arm_and_hold(client)
        assert not s.calibrated
        client.send(m.SetPrescription(session_token=TOKEN, prescription=hybrid_prescription()))
        time.sleep(0.2)
        s2 = client.latest_state()
        assert s2 is not None
        assert s2.prescription is None
        assert s2.mode.value == "hold"
        assert any("calibration" in e.message for e in client.drain_events())
        # Calibration can only be confirmed while disarmed; another session cannot arm.
        client.send(m.Disarm(session_token=TOKEN))
        wait(client, lambda s: not s.armed)
        client.send(m.ConfirmCalibration(session_token="intruder"))
        client.send(m.Arm(session_token="intruder"))
        time.sleep(0.2)
        s2 = client.latest_state()
        assert s2 is not None
        assert not s2.calibrated
        assert not s2.armed
        client.send(m.ConfirmCalibration(session_token=TOKEN))
        wait(client, lambda s: s.calibrated)
        arm_and_hold(client)
        client.send(m.SetPrescription(session_token=TOKEN, prescription=hybrid_prescription()))
        wait(client, lambda s: s.mode.value == "stiffness_hybrid" and s.ramp_progress >= 1.0)
        assert monitor.violations(client.config.limits) == []
