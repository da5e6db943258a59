"""Tests of the AK70-10 firmware twin, stepped explicitly (deterministic, no wall clock)."""

from __future__ import annotations

import itertools
import uuid

import numpy as np
import pytest

from hardware.ak70_10 import (
    MOTOR_MODELS,
    SpecialFrame,
    decode_command,
    decode_reply,
    encode_command,
)
from hardware.can_driver import BusConfig, FramePort, RawFrame
from hardware.sim.firmware_twin import (
    FirmwareTwin,
    FirmwareTwinGroup,
    InertiaPlant,
    MotorStatePlantAdapter,
    TwinConfig,
)

AK70 = MOTOR_MODELS["AK70-10"]
ENTER = SpecialFrame.ENTER_MOTOR_MODE.data
EXIT = SpecialFrame.EXIT_MOTOR_MODE.data


def _cmd(p: float = 0.0, v: float = 0.0, kp: float = 0.0, kd: float = 0.0, t: float = 0.0) -> bytes:
    return encode_command(
        AK70, p_des_rad=p, v_des_rad_per_s=v, kp_nm_per_rad=kp, kd_nms_per_rad=kd, t_ff_nm=t
    ).data


def test_pd_law_uses_quantised_command_and_saturates() -> None:
    twin = FirmwareTwin()
    twin.receive(ENTER, 0.0)
    data = _cmd(p=1.0, v=0.5, kp=20.0, kd=0.5, t=0.3)
    twin.receive(data, 0.001)
    c = decode_command(AK70, data)  # what the firmware sees, after quantisation
    assert twin.command == c
    expected = (
        c.kp_nm_per_rad * (c.p_des_rad - 0.2)
        + c.kd_nms_per_rad * (c.v_des_rad_per_s - 0.1)
        + c.t_ff_nm
    )
    assert twin.commanded_torque(0.2, 0.1) == pytest.approx(expected, abs=1e-12)
    assert expected != pytest.approx(20.0 * 0.8 + 0.5 * 0.4 + 0.3, abs=1e-6)  # quantised ≠ ideal
    twin.receive(_cmd(p=12.5, kp=500.0), 0.002)
    assert twin.commanded_torque(-12.5, 0.0) == 25.0
    assert twin.commanded_torque(12.5, 50.0) < 25.0
    twin.receive(_cmd(t=-100.0), 0.003)  # clamped by the encoder to -25
    assert twin.commanded_torque(0.0, 0.0) == -25.0


def test_no_torque_outside_motor_mode_but_replies_to_everything() -> None:
    twin = FirmwareTwin()
    assert twin.receive(_cmd(t=5.0), 0.0) is not None  # answered ...
    assert twin.commanded_torque(0.0, 0.0) == 0.0  # ... but ignored before enter
    assert twin.receive(ENTER, 0.0) is not None
    assert twin.commanded_torque(0.0, 0.0) == pytest.approx(0.0, abs=0.01)  # zero command
    twin.receive(_cmd(t=5.0), 0.0)
    assert twin.commanded_torque(0.0, 0.0) == pytest.approx(5.0, abs=0.02)
    assert twin.receive(EXIT, 0.0) is not None
    assert not twin.in_motor_mode
    assert twin.commanded_torque(0.0, 0.0) == 0.0
    assert twin.frames_received == 4


@pytest.mark.parametrize("dlc", [6, 8])
@pytest.mark.parametrize("arb", ["motor_id", "zero"])
def test_reply_format(dlc: int, arb: str) -> None:
    twin = FirmwareTwin(
        TwinConfig(motor_id=7, reply_dlc=dlc, reply_arbitration_id=arb)  # type: ignore[arg-type]
    )
    twin.state.q_rad, twin.state.qd_rad_per_s = 0.5, -1.0
    reply = twin.receive(ENTER, 0.0)
    assert reply is not None
    assert reply.frame.arbitration_id == (7 if arb == "motor_id" else 0)
    assert len(reply.frame.data) == dlc
    r = decode_reply(AK70, reply.frame.data)
    assert r.motor_id == 7
    assert r.p_rad == pytest.approx(0.5, abs=4e-4)
    assert r.v_rad_per_s == pytest.approx(-1.0, abs=0.03)
    assert (r.temperature_c is None) == (dlc == 6)


def test_watchdog_disabled_by_default() -> None:
    twin = FirmwareTwin()
    twin.receive(ENTER, 0.0)
    twin.receive(_cmd(t=3.0), 0.0)
    twin.check_watchdog(100.0)
    assert not twin.watchdog_tripped
    assert twin.commanded_torque(0.0, 0.0) == pytest.approx(3.0, abs=0.02)


def test_watchdog_goes_limp_after_timeout_and_new_command_resumes() -> None:
    twin = FirmwareTwin(TwinConfig(can_timeout_s=0.025))
    twin.receive(ENTER, 0.0)
    twin.receive(_cmd(p=1.0, kp=50.0, kd=1.0, t=3.0), 0.0)
    twin.check_watchdog(0.02)
    assert not twin.watchdog_tripped
    twin.check_watchdog(0.03)
    assert twin.watchdog_tripped
    assert twin.command.kp_nm_per_rad == 0.0
    assert twin.command.kd_nms_per_rad == 0.0
    assert twin.commanded_torque(0.0, 1.0) == pytest.approx(0.0, abs=0.01)
    twin.receive(_cmd(t=2.0), 0.04)
    assert not twin.watchdog_tripped
    assert twin.commanded_torque(0.0, 0.0) == pytest.approx(2.0, abs=0.02)


def test_thermal_model_heats_with_torque_and_cools() -> None:
    twin = FirmwareTwin(TwinConfig(heating_c_per_nm2_s=0.01, cooling_time_constant_s=100.0))
    temps = []
    for _ in range(100):
        twin.advance_thermal(10.0, 0.1)  # 10 N·m for 10 s: +1 °C/s initially
        temps.append(twin.temperature_c)
    assert all(b > a for a, b in itertools.pairwise(temps))
    assert 30.0 < twin.temperature_c < 36.0
    hot = twin.temperature_c
    twin.advance_thermal(0.0, 10.0)
    assert 25.0 < twin.temperature_c < hot


def test_drops_are_deterministic_when_seeded() -> None:
    def pattern(seed: int) -> list[bool]:
        twin = FirmwareTwin(TwinConfig(seed=seed))
        twin.faults.drop_probability = 0.5
        return [twin.receive(ENTER, 0.0) is None for _ in range(200)]

    assert pattern(3) == pattern(3)
    assert pattern(3) != pattern(4)
    assert 50 < sum(pattern(3)) < 150


def test_injected_faults() -> None:
    twin = FirmwareTwin()
    twin.faults.drop_next = 2
    assert twin.receive(ENTER, 0.0) is None
    assert twin.receive(ENTER, 0.0) is None
    assert twin.receive(ENTER, 0.0) is not None
    twin.faults.reply_delay_s = 0.01
    reply = twin.receive(ENTER, 1.0)
    assert reply is not None
    assert reply.due_s == pytest.approx(1.01)
    twin.faults.error_code = 5
    twin.faults.temperature_c = 90.0
    reply = twin.receive(ENTER, 2.0)
    assert reply is not None
    assert reply.frame.data[6:] == bytes([90, 5])
    twin.faults.reply_length = 3
    reply = twin.receive(ENTER, 2.0)
    assert reply is not None
    assert len(reply.frame.data) == 3
    twin.faults.silent = True
    assert twin.receive(_cmd(t=1.0), 3.0) is None
    assert twin.commanded_torque(0.0, 0.0) == pytest.approx(1.0, abs=0.02)  # still obeys


def test_set_zero_moves_the_reported_zero_and_silences() -> None:
    twin = FirmwareTwin(TwinConfig(zeroing_silence_s=1.2))
    twin.state.q_rad = 0.7
    assert twin.receive(SpecialFrame.SET_ZERO.data, 10.0) is None
    assert twin.p_rad == 0.0
    assert twin.receive(ENTER, 11.0) is None  # writing flash: deaf and mute
    assert not twin.in_motor_mode
    reply = twin.receive(ENTER, 11.3)
    assert reply is not None
    assert decode_reply(AK70, reply.frame.data).p_rad == pytest.approx(0.0, abs=4e-4)


def _group(plant: InertiaPlant | MotorStatePlantAdapter | None = None) -> FirmwareTwinGroup:
    twins = [FirmwareTwin(TwinConfig(motor_id=i)) for i in (1, 2)]
    return FirmwareTwinGroup(twins, channel=f"twin-{uuid.uuid4().hex}", plant=plant)


def test_group_pd_law_converges_on_inertia_plant() -> None:
    with _group(InertiaPlant([0.01, 0.02], [0.0, 0.0])) as group:
        group.handle(RawFrame(1, ENTER), 0.0)
        group.handle(RawFrame(2, ENTER), 0.0)
        group.handle(RawFrame(1, _cmd(p=0.5, kp=10.0, kd=0.5)), 0.0)
        group.handle(RawFrame(2, _cmd(p=-0.3, kp=10.0, kd=0.8)), 0.0)
        group.advance(1.0)
        assert group.sim_time_s == pytest.approx(1.0)
        assert group.twins[1].p_rad == pytest.approx(0.5, abs=0.01)
        assert group.twins[2].p_rad == pytest.approx(-0.3, abs=0.01)
        assert abs(group.twins[1].state.qd_rad_per_s) < 0.05


def test_group_answers_on_the_virtual_bus() -> None:
    channel = f"twin-{uuid.uuid4().hex}"
    twins = [FirmwareTwin(TwinConfig(motor_id=i, reply_arbitration_id="zero")) for i in (1, 2)]
    with (
        FirmwareTwinGroup(twins, channel=channel) as group,
        FramePort.open(BusConfig(interface="virtual", channel=channel)) as host,
    ):
        host.send(RawFrame(2, ENTER))
        host.send(RawFrame(1, ENTER))
        host.send(RawFrame(3, ENTER))  # nobody
        host.send(RawFrame(1, ENTER[:6]))  # wrong DLC: ignored, as by firmware
        assert group.poll(0.0, timeout_s=1.0) == 2
        replies = [host.recv(1.0), host.recv(1.0)]
        assert host.recv(0.0) is None
        assert [r.data[0] for r in replies if r is not None] == [2, 1]
        assert all(r is not None and r.arbitration_id == 0 for r in replies)


def test_group_drives_the_arm_plant() -> None:
    from hardware.sim.plant import ArmPlant

    with _group(MotorStatePlantAdapter(ArmPlant(q_rad=(0.1, 0.2)))) as group:
        assert group.twins[1].state.q_rad == pytest.approx(0.1)  # initial state read
        for i in (1, 2):
            group.handle(RawFrame(i, ENTER), 0.0)
        group.handle(RawFrame(1, _cmd(t=1.0)), 0.0)
        group.advance(0.02)
        assert group.twins[1].state.qd_rad_per_s > 0.0
        assert np.isfinite(group.twins[2].state.q_rad)
