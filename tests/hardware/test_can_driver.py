"""The CAN driver against the firmware twin on the real python-can virtual bus (no mocks)."""

from __future__ import annotations

import copy
import errno
import itertools
import math
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal

import can
import pytest
from can.interfaces.virtual import VirtualBus
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hardware.ak70_10 import MOTOR_MODELS, SpecialFrame, decode_command, encode_command, quantum
from hardware.can_driver import (
    BusConfig,
    DriverSettings,
    FaultKind,
    FramePort,
    MotorBus,
    MotorCommand,
    MotorConfig,
    RawFrame,
    _Frame,
)
from hardware.can_errors import BusClosedError, BusOpenError
from hardware.commissioning import (
    home_at_reference,
    homing_offset_rad,
    set_zero_position,
    wait_until_responsive,
)
from hardware.sim.firmware_twin import FirmwareTwin, FirmwareTwinGroup, InertiaPlant, TwinConfig

AK70 = MOTOR_MODELS["AK70-10"]
MOTORS = [MotorConfig(1, name="shoulder"), MotorConfig(2, name="elbow")]
GENEROUS = DriverSettings(reply_timeout_s=0.5, miss_threshold=3)
ZERO_FRAME = bytes.fromhex("7F FF 7F F0 00 00 07 FF")


@contextmanager
def rig(
    *,
    reply_dlc: Literal[6, 8] = 8,
    reply_arb: Literal["motor_id", "zero"] = "motor_id",
    driver_settings: DriverSettings = GENEROUS,
    q0_rad: tuple[float, float] = (0.0, 0.0),
    **twin_options: Any,
) -> Iterator[tuple[MotorBus, FirmwareTwinGroup, FramePort]]:
    """Driver + twin pair (own thread, real time) + a bus monitor, on a fresh virtual channel."""
    channel = f"rig-{uuid.uuid4().hex}"
    twins = [
        FirmwareTwin(
            TwinConfig(
                motor_id=m.motor_id,
                reply_dlc=reply_dlc,
                reply_arbitration_id=reply_arb,
                **twin_options,
            )
        )
        for m in MOTORS
    ]
    plant = InertiaPlant([0.01, 0.01], [0.05, 0.05], q0_rad=q0_rad)
    group = FirmwareTwinGroup(twins, channel=channel, plant=plant)
    monitor = FramePort.open(BusConfig(interface="virtual", channel=channel))
    driver = MotorBus.open(
        BusConfig(interface="virtual", channel=channel), MOTORS, settings=driver_settings
    )
    group.start()
    try:
        yield driver, group, monitor
    finally:
        driver.close()
        group.close()
        monitor.close()
        assert group.thread_error is None


def drain(port: FramePort) -> list[RawFrame]:
    frames = []
    while (f := port.recv(0.0)) is not None:
        frames.append(f)
    return frames


def commands_sent(frames: list[RawFrame]) -> list[tuple[int, bytes]]:
    """Frames the host sent (the twins reply on arbitration ID 0 in the tests that use this)."""
    return [(f.arbitration_id, f.data) for f in frames if f.arbitration_id != 0]


def kinds(faults: tuple[Any, ...]) -> set[tuple[FaultKind, int | None]]:
    return {(f.kind, f.motor_id) for f in faults}


# ---------------------------------------------------------------------------- lifecycle


def test_enable_cycle_disable() -> None:
    with rig(reply_arb="zero") as (driver, group, monitor):
        result = driver.enable()
        assert result.faults == ()
        assert result.all_replied
        assert all(t.in_motor_mode for t in group.twins.values())
        sent = commands_sent(drain(monitor))
        enter = SpecialFrame.ENTER_MOTOR_MODE.data
        zeros = [(1, ZERO_FRAME), (2, ZERO_FRAME)]
        assert sent == [*zeros, (1, enter), (2, enter), *zeros]
        target = {1: MotorCommand(0.5, 0.0, 10.0, 0.5, 0.0), 2: MotorCommand.zero()}
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            result = driver.cycle(target)
            assert result.faults == ()
            if (
                abs(result.replies[1].p_rad - 0.5) < 0.05
                and abs(result.replies[1].v_rad_per_s) < 0.1
            ):
                break
        assert result.replies[1].p_rad == pytest.approx(0.5, abs=0.05)
        status = result.status[1]
        assert status.consecutive_misses == 0
        assert status.age_s(time.monotonic()) < 5.0
        assert result.replies[1].temperature_c is not None
        result = driver.disable()
        assert result.faults == ()
        assert not any(t.in_motor_mode for t in group.twins.values())
        sent = commands_sent(drain(monitor))
        exit_ = SpecialFrame.EXIT_MOTOR_MODE.data
        assert sent[-4:] == [(1, ZERO_FRAME), (2, ZERO_FRAME), (1, exit_), (2, exit_)]
        assert not any(data == SpecialFrame.SET_ZERO.data for _, data in sent)


def test_cycle_requires_exactly_the_configured_motors() -> None:
    with rig() as (driver, _, _):
        with pytest.raises(ValueError, match="must name motors"):
            driver.cycle({1: MotorCommand.zero()})
        with pytest.raises(ValueError, match="must name motors"):
            driver.cycle({i: MotorCommand.zero() for i in (1, 2, 3)})


@pytest.mark.parametrize("dlc", [6, 8])
@pytest.mark.parametrize("arb", ["motor_id", "zero"])
def test_replies_matched_on_data0(dlc: Literal[6, 8], arb: Literal["motor_id", "zero"]) -> None:
    with rig(reply_dlc=dlc, reply_arb=arb, q0_rad=(0.25, -0.75)) as (driver, _, _):
        result = driver.zero_command()
        assert result.faults == ()
        assert result.all_replied
        assert result.replies[1].motor_id == 1
        assert result.replies[1].p_rad == pytest.approx(0.25, abs=1e-3)
        assert result.replies[2].p_rad == pytest.approx(-0.75, abs=1e-3)
        assert (result.replies[2].temperature_c is None) == (dlc == 6)
        assert (result.replies[2].error is None) == (dlc == 6)


@pytest.mark.parametrize("late_motor", [1, 2])
def test_replies_in_either_order(late_motor: int) -> None:
    with rig(reply_arb="zero", q0_rad=(0.1, 0.2)) as (driver, group, monitor):
        group.set_faults(late_motor, reply_delay_s=0.05)
        result = driver.zero_command()
        assert result.all_replied
        assert result.faults == ()
        assert result.replies[1].p_rad == pytest.approx(0.1, abs=1e-3)
        assert result.replies[2].p_rad == pytest.approx(0.2, abs=1e-3)
        order = [f.data[0] for f in drain(monitor) if f.arbitration_id == 0]
        assert order[-1] == late_motor  # the late motor's reply really came second


# ---------------------------------------------------------------------------- faults


def test_missed_replies_fault_after_n_consecutive() -> None:
    quick = DriverSettings(reply_timeout_s=0.25, miss_threshold=3)
    with rig(driver_settings=quick) as (driver, group, _):
        group.set_faults(1, silent=True)
        for n in (1, 2):
            result = driver.zero_command()
            assert 1 not in result.replies
            assert 2 in result.replies
            assert result.status[1].consecutive_misses == n
            assert (FaultKind.MISSED_REPLIES, 1) not in kinds(result.faults)
        result = driver.zero_command()
        assert kinds(result.faults) == {(FaultKind.MISSED_REPLIES, 1)}
        assert result.status[1].consecutive_misses == 3
        assert result.status[2].consecutive_misses == 0
        group.reset_faults()
        result = driver.zero_command()
        assert result.faults == ()
        assert result.status[1].consecutive_misses == 0


def test_a_single_drop_is_not_a_fault() -> None:
    with rig(driver_settings=DriverSettings(reply_timeout_s=0.25)) as (driver, group, _):
        group.set_faults(2, drop_next=1)
        result = driver.zero_command()
        assert 2 not in result.replies
        assert result.faults == ()
        assert driver.zero_command().all_replied


def test_late_reply_is_discarded_not_matched_to_the_next_cycle() -> None:
    quick = DriverSettings(reply_timeout_s=0.1)
    with rig(driver_settings=quick) as (driver, group, _):
        group.set_faults(1, reply_delay_s=0.3)
        assert 1 not in driver.zero_command().replies
        group.reset_faults()
        deadline = time.monotonic() + 10.0
        while group.pending_replies and time.monotonic() < deadline:
            time.sleep(0.01)  # wait until the late reply is on the bus
        result = driver.zero_command()
        assert result.late_frames == 1
        assert result.all_replied


def test_enable_aborts_when_a_motor_is_silent() -> None:
    with rig(driver_settings=DriverSettings(reply_timeout_s=0.2)) as (driver, group, _):
        group.set_faults(2, silent=True)
        result = driver.enable()
        assert not result.all_replied
        assert not any(t.in_motor_mode for t in group.twins.values())


@pytest.mark.parametrize(("code", "text"), [(2, "over-current"), (42, "unknown")])
def test_motor_error_code_becomes_a_fault(code: int, text: str) -> None:
    with rig() as (driver, group, _):
        group.set_faults(2, error_code=code)
        result = driver.zero_command()
        assert kinds(result.faults) == {(FaultKind.MOTOR_ERROR, 2)}
        assert text in result.faults[0].message
        assert result.faults[0].t_monotonic_s <= time.monotonic()


def test_over_temperature_fault() -> None:
    settings_ = DriverSettings(reply_timeout_s=0.5, over_temperature_c=70.0)
    with rig(driver_settings=settings_) as (driver, group, _):
        group.set_faults(1, temperature_c=69.0)
        assert driver.zero_command().faults == ()
        group.set_faults(1, temperature_c=75.0)
        result = driver.zero_command()
        assert kinds(result.faults) == {(FaultKind.OVER_TEMPERATURE, 1)}
        assert "75" in result.faults[0].message


def test_over_temperature_from_the_thermal_model() -> None:
    settings_ = DriverSettings(reply_timeout_s=0.5, over_temperature_c=40.0)
    # absurd heating so a few hundred ms at 20 N·m crosses 40 °C
    with rig(driver_settings=settings_, heating_c_per_nm2_s=1.0) as (driver, _, _):
        assert driver.enable().faults == ()
        push = {1: MotorCommand(t_ff_nm=20.0), 2: MotorCommand.zero()}
        deadline = time.monotonic() + 15.0
        seen: set[tuple[FaultKind, int | None]] = set()
        while time.monotonic() < deadline and not seen:
            seen = kinds(driver.cycle(push).faults)
            time.sleep(0.005)
        assert seen == {(FaultKind.OVER_TEMPERATURE, 1)}
        assert driver.safe_state().replies[1].temperature_c is not None


def test_decode_error_fault() -> None:
    with rig() as (driver, group, _):
        group.set_faults(1, reply_length=5)
        result = driver.zero_command()
        assert (FaultKind.DECODE_ERROR, 1) in kinds(result.faults)
        assert "6 or 8 bytes" in next(f.message for f in result.faults)


@pytest.mark.parametrize(
    ("arbitration_id", "kind"), [(0x004, FaultKind.ERROR_FRAME), (0x040, FaultKind.BUS_OFF)]
)
def test_error_frames_become_faults(arbitration_id: int, kind: FaultKind) -> None:
    with rig() as (driver, _, monitor):
        monitor.send(RawFrame(arbitration_id, bytes(8), is_error_frame=True))
        result = driver.zero_command()
        assert kinds(result.faults) == {(kind, None)}
        assert result.all_replied


class NoAckBus(VirtualBus):
    """A virtual bus whose send fails like SocketCAN when nothing ACKs (ENOBUFS)."""

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("Failed to transmit: [Errno 105] No buffer space available")


def test_transmit_failure_is_a_fault_not_an_exception() -> None:
    driver = MotorBus(NoAckBus(channel=f"noack-{uuid.uuid4().hex}"), MOTORS, settings=GENEROUS)
    with driver:
        result = driver.zero_command()
        assert kinds(result.faults) == {
            (FaultKind.TRANSMIT_FAILURE, 1),
            (FaultKind.TRANSMIT_FAILURE, 2),
        }
        assert "No buffer space" in result.faults[0].message
        assert result.status[1].consecutive_misses == 1
        result = driver.safe_state()  # never raises; two more exchanges reach the miss threshold
        assert {f.kind for f in result.faults} == {
            FaultKind.TRANSMIT_FAILURE,
            FaultKind.MISSED_REPLIES,
        }


def test_shut_down_bus_gives_faults_then_closed_driver_refuses() -> None:
    bus = can.Bus(interface="virtual", channel=f"down-{uuid.uuid4().hex}", ignore_config=True)
    driver = MotorBus(bus, MOTORS, settings=GENEROUS)
    bus.shutdown()
    result = driver.zero_command()
    assert {FaultKind.TRANSMIT_FAILURE, FaultKind.RECEIVE_FAILURE} <= {
        f.kind for f in result.faults
    }
    driver.close()
    with pytest.raises(BusClosedError):
        driver.zero_command()
    assert {f.kind for f in driver.safe_state().faults} == {FaultKind.TRANSMIT_FAILURE}


def test_open_failure_is_wrapped() -> None:
    with pytest.raises(BusOpenError, match="no-such-interface") as info:
        MotorBus.open(BusConfig(interface="no-such-interface", channel="x"), MOTORS)
    assert isinstance(info.value.__cause__, NotImplementedError)


def test_config_validation() -> None:
    with pytest.raises(ValueError, match="motor_id must be in 1"):
        MotorConfig(0)
    with pytest.raises(ValueError, match="unknown codec variant"):
        MotorConfig(1, codec="mit_v9")
    with pytest.raises(ValueError, match="miss_threshold must be"):
        DriverSettings(miss_threshold=0)
    with pytest.raises(ValueError, match="unique"):
        MotorBus(NoAckBus(channel="dup"), [MotorConfig(1), MotorConfig(1)])


# ---------------------------------------------------------------------------- bus monitor fuzz

_any_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e3, 1e3),
    st.sampled_from([0.0, -0.0, 12.5, -12.5, 25.0, 500.0, 5.0, 1e308, -1e308]),
)
_command = st.builds(MotorCommand, _any_float, _any_float, _any_float, _any_float, _any_float)


def test_fuzzed_commands_never_put_out_of_range_or_nan_on_the_bus() -> None:
    fields = ("p_des_rad", "v_des_rad_per_s", "kp_nm_per_rad", "kd_nms_per_rad", "t_ff_nm")
    ranges = (AK70.p_rad, AK70.v_rad_per_s, AK70.kp_nm_per_rad, AK70.kd_nms_per_rad, AK70.t_nm)
    bits = (16, 12, 12, 12, 12)

    with rig(reply_arb="zero") as (driver, _, monitor):

        @settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
        @given(c1=_command, c2=_command)
        def check(c1: MotorCommand, c2: MotorCommand) -> None:
            drain(monitor)
            commands = {1: c1, 2: c2}
            result = driver.cycle(commands)
            sent = commands_sent(drain(monitor))
            assert [i for i, _ in sent] == [1, 2]  # exactly one frame per motor
            clamps = {c.motor_id: c.fields for c in result.clamps}
            for motor_id, data in sent:
                cmd = commands[motor_id]
                on_bus = decode_command(AK70, data)  # raises if it were a special frame
                invalid = (FaultKind.INVALID_COMMAND, motor_id) in kinds(result.faults)
                assert invalid == (not cmd.is_finite())
                if invalid:  # NaN/inf never reaches the bus: the zero command goes instead
                    assert data == ZERO_FRAME
                    continue
                for name, rng, n in zip(fields, ranges, bits, strict=True):
                    x = getattr(cmd, name)
                    y = getattr(on_bus, name)
                    assert math.isfinite(y)
                    assert rng.contains(y)
                    assert (name in clamps.get(motor_id, frozenset())) == (not rng.contains(x))
                    x_in = min(max(x, rng.min_value), rng.max_value)
                    assert abs(y - x_in) <= 2 * quantum(rng, n) + 1e-9
            assert result.all_replied

        check()


def test_fuzz_helper_matches_codec() -> None:
    # the monitor decodes the same bytes the codec produced
    enc = encode_command(
        AK70, p_des_rad=0.0, v_des_rad_per_s=0.0, kp_nm_per_rad=0.0, kd_nms_per_rad=0.0, t_ff_nm=0
    )
    assert enc.data == ZERO_FRAME


# ---------------------------------------------------------------------------- commissioning


def test_set_zero_is_explicit_and_the_motor_goes_silent() -> None:
    quick = DriverSettings(reply_timeout_s=0.1, miss_threshold=100)
    with rig(driver_settings=quick, zeroing_silence_s=0.3, q0_rad=(0.4, 0.0)) as (driver, _, _):
        with pytest.raises(ValueError, match="flash"):
            set_zero_position(driver, 1, confirm_writes_flash=False)
        result = set_zero_position(driver, 1, confirm_writes_flash=True)
        assert 1 not in result.replies
        result = wait_until_responsive(driver, timeout_s=10.0)
        assert result.all_replied
        assert result.replies[1].p_rad == pytest.approx(0.0, abs=1e-3)


def test_homing() -> None:
    turn = 2 * math.pi / 10
    assert homing_offset_rad(0.05, 0.05 + 2 * turn, 10.0) == pytest.approx(2 * turn)
    assert homing_offset_rad(0.1, 0.0, 10.0) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="ambiguous"):
        homing_offset_rad(0.0, turn / 2, 10.0)
    with rig(q0_rad=(0.02, -0.03)) as (driver, _, _):
        result = home_at_reference(driver, {1: 0.02 + turn, 2: -0.03 - turn})
        assert result.offsets_rad[1] == pytest.approx(turn)
        assert result.offsets_rad[2] == pytest.approx(-turn)
        assert abs(result.residuals_rad[1]) < 1e-3


@pytest.mark.parametrize("field", range(5))
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_motor_command_is_finite_checks_every_field(field: int, bad: float) -> None:
    values = [0.5, -1.0, 10.0, 0.5, 1e30]
    assert MotorCommand(*values).is_finite()
    values[field] = bad
    assert not MotorCommand(*values).is_finite()


def test_frames_sent_copy_like_python_can_messages() -> None:
    """The driver's frames deep-copy (as the virtual bus does per receiver) to an equal,
    independent ``can.Message``."""
    fields: dict[str, Any] = {
        "timestamp": 12.5,
        "arbitration_id": 0x7A,
        "is_extended_id": False,
        "channel": "vcan-x",
        "data": bytes(range(8)),
    }
    frame, reference = _Frame(**fields), can.Message(**fields)
    for other in (_Frame(**fields, is_error_frame=True), _Frame(**{**fields, "data": b"\x01"})):
        assert not copy.deepcopy(other).equals(reference)
    duplicate = copy.deepcopy(frame)
    assert type(duplicate) is can.Message
    assert duplicate.equals(copy.deepcopy(reference))
    assert duplicate.data == reference.data
    assert duplicate.data is not frame.data


class LockStepBus(VirtualBus):
    """A virtual bus whose ``send`` lets the twins answer at once (the simulated arm's way)."""

    group: FirmwareTwinGroup | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        super().send(msg, timeout)
        if self.group is not None:
            self.group.poll(0.0)


def test_replies_received_before_a_late_look_still_count() -> None:
    """A host preempted past the reply deadline takes the replies waiting for it (and waits
    no longer for a motor that did not answer)."""
    channel = f"late-look-{uuid.uuid4().hex}"
    ticks = itertools.count()

    def clock() -> float:  # every look at the clock is 10 ms later: always past the deadline
        return next(ticks) * 0.01

    twins = [FirmwareTwin(TwinConfig(motor_id=m.motor_id)) for m in MOTORS]
    with FirmwareTwinGroup(twins, channel=channel) as group:
        bus = LockStepBus(channel=channel)
        bus.group = group
        settings = DriverSettings(reply_timeout_s=0.003, miss_threshold=1)
        with MotorBus(bus, MOTORS, settings=settings, clock=clock) as driver:
            result = driver.zero_command()
            assert result.faults == ()
            assert result.all_replied
            group.set_faults(2, silent=True)
            result = driver.zero_command()
            assert set(result.replies) == {1}
            assert kinds(result.faults) == {(FaultKind.MISSED_REPLIES, 2)}


def test_the_state_is_stamped_when_the_frames_went_out_not_when_the_replies_were_read() -> None:
    """A motor answers with its state on receiving its frame: the sample time is right after
    the last send, however long reading the replies takes (here each receive costs 4 ms)."""
    channel = f"sample-time-{uuid.uuid4().hex}"
    now = [100.0]

    class SlowReceiveBus(LockStepBus):
        fail_sends = False

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            if self.fail_sends:
                raise OSError(errno.ENOBUFS, "No buffer space available")
            super().send(msg, timeout)

        def recv(self, timeout: float | None = None) -> can.Message | None:
            now[0] += 0.004
            return super().recv(0.0)

    twins = [FirmwareTwin(TwinConfig(motor_id=m.motor_id)) for m in MOTORS]
    with FirmwareTwinGroup(twins, channel=channel) as group:
        bus = SlowReceiveBus(channel=channel)
        bus.group = group
        with MotorBus(bus, MOTORS, settings=GENEROUS, clock=lambda: now[0]) as driver:
            for _ in range(3):
                t0 = now[0]
                result = driver.zero_command()
                assert result.all_replied
                assert result.started_monotonic_s == t0
                # only the stale-frame drain (one empty receive) came before the sends
                assert result.sampled_monotonic_s == pytest.approx(t0 + 0.004)
                assert result.finished_monotonic_s >= result.sampled_monotonic_s + 0.008
            bus.fail_sends = True  # nothing went out: the sample time is the exchange's start
            result = driver.zero_command()
            assert not result.replies
            assert result.sampled_monotonic_s == result.started_monotonic_s
