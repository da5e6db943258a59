"""The device's e-stop button (SAFETY.md rule 7) on gpiozero's own mock pins, read by the real
control loop over the simulated arm, cycle by cycle in the test's time base: a press (or a
broken wire) is the software e-stop's latch within one cycle, the latch outlives the release,
arming and acknowledging are refused while it is pressed; no button configured changes
nothing; a configured input that cannot be opened stops the control process from starting.

The wiring is the default: a normally-closed contact from GPIO 17 to ground with the Pi's
pull-up. Released, the contact holds the line low (``drive_low``); pressed, or with its wire
broken, the pull-up takes it high.
"""

from __future__ import annotations

import queue
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from typing import TypeVar

import pytest
from gpiozero import Device
from gpiozero.pins.mock import MockFactory, MockPin

from backend.control import ControlClient, ControlConfig, ControlProcessError, SimArmConfig
from backend.control import messages as m
from backend.control.config import ControllerConfig, DeviceEStopConfig, SupervisorConfig
from backend.control.device_estop import open_device_estop
from backend.control.loop import Channels, ControlLoop
from backend.control.messages import DeviceEStopState, EventKind, FaultCode, Refusal
from backend.control.sim_arm import SimulatedArm
from hardware.ak70_10 import SpecialFrame
from hardware.arm import DEFAULT_GEOMETRY
from hardware.gpio_estop import EStopInputError, GpioEStopInput, Wiring
from tests.backend.control.helpers import BusMonitor

C = TypeVar("C", bound=m.Command)
PIN = 17
PERIOD_S = 0.002
TOKEN = "therapist-session-1"
PRESSED_REFUSAL = "the device e-stop is pressed — release it first"


@pytest.fixture
def pins() -> Iterator[MockFactory]:
    """gpiozero's mock pin factory as every device's default, for this test only."""
    previous = Device.pin_factory
    factory = MockFactory()
    Device.pin_factory = factory
    try:
        yield factory
    finally:
        factory.reset()
        Device.pin_factory = previous


class Rig:
    """The real control loop over the simulated arm, one cycle per :meth:`cycle`, with a bus
    monitor; time advances one period per cycle."""

    def __init__(self, button: DeviceEStopConfig | None, *, release_first: bool = True) -> None:
        channel = f"device-estop-{uuid.uuid4().hex[:10]}"
        self.config = ControlConfig(
            arm=SimArmConfig(channel=channel),
            supervisor=SupervisorConfig(auto_confirm_calibration=True),
            controller=ControllerConfig(ramp_s=0.02),
            device_estop=button,
        )
        self.monitor = BusMonitor(channel)
        self.channels = Channels(
            commands=queue.Queue(),
            snapshots=queue.Queue(),
            events=queue.Queue(),
            blackbox=queue.Queue(),
            ready=threading.Event(),
            stop=threading.Event(),
        )
        self.input = None if button is None else open_device_estop(button, real_arm=False)
        self.pin: MockPin | None = None
        if button is not None:
            pin = Device.pin_factory.pin(button.pin_bcm)
            if release_first:
                pin.drive_low()  # the closed contact holds the line low
            self.pin = pin
        arm = SimulatedArm(self.config.arm, DEFAULT_GEOMETRY)  # type: ignore[arg-type]
        self.loop = ControlLoop(self.config, arm, self.channels, device_estop=self.input)
        self.t = time.monotonic()
        self.events: list[m.Event] = []

    def cmd(self, cls: Callable[..., C]) -> C:
        return cls(session_token=TOKEN, issued_monotonic_s=self.t)

    def cycle(self, *commands: m.Command, heartbeat: bool = True) -> None:
        """One control cycle (with the session's heartbeat, unless told otherwise)."""
        self.t += PERIOD_S
        if heartbeat:
            self.channels.commands.put(m.Heartbeat(session_token=TOKEN, issued_monotonic_s=self.t))
        for c in commands:
            self.channels.commands.put(c)
        self.loop.cycle(self.t)
        while True:
            try:
                self.events.append(self.channels.events.get_nowait())
            except queue.Empty:
                return

    def arm(self) -> None:
        self.cycle()
        self.cycle(self.cmd(m.Arm))
        assert self.loop.supervisor.armed, self.events[-3:]
        for _ in range(20):  # the HOLD ramp (20 ms) is in
            self.cycle()

    def button(self) -> DeviceEStopState:
        """The button's state in the loop's snapshot."""
        return self.loop.snapshot(self.loop.state, self.t).device_estop

    def latched(self) -> list[FaultCode]:
        return [f.code for f in self.loop.supervisor.latched]

    def refusals(self) -> list[tuple[Refusal | None, str]]:
        return [(e.refusal, e.message) for e in self.events if e.kind is EventKind.COMMAND_REJECTED]

    def exits_seen(self, since_s: float) -> set[int]:
        """Motors that got an exit-motor-mode frame after ``since_s`` (the safe state)."""
        deadline = time.monotonic() + 10.0
        seen: set[int] = set()
        while time.monotonic() < deadline and seen != {1, 2}:
            seen = {
                s.motor_id for s in self.monitor.specials(SpecialFrame.EXIT_MOTOR_MODE, since_s)
            }
            time.sleep(0.01)
        return seen

    def close(self) -> None:
        self.loop.shutdown()
        self.monitor.close()


@pytest.fixture
def rig(pins: MockFactory) -> Iterator[Rig]:
    r = Rig(DeviceEStopConfig(pin_bcm=PIN, debounce_s=0.0099))
    try:
        yield r
    finally:
        r.close()


def _pin(rig: Rig) -> MockPin:
    assert rig.pin is not None
    return rig.pin


def test_a_press_stops_the_armed_arm_in_the_next_cycle_and_latches_the_estop(rig: Rig) -> None:
    rig.arm()
    assert rig.button() is DeviceEStopState.RELEASED
    before = time.monotonic()
    cycles = rig.loop.cycles
    _pin(rig).drive_high()  # pressed: the contact opens, the pull-up takes the line high
    rig.cycle()
    assert rig.loop.cycles == cycles + 1
    assert not rig.loop.supervisor.armed
    assert rig.latched() == [FaultCode.ESTOP]
    assert rig.exits_seen(before) == {1, 2}  # that one cycle's exchange was the safe state
    assert rig.button() is DeviceEStopState.PRESSED
    alarm = rig.loop.supervisor.latched[0].message
    assert alarm == "e-stop from the e-stop button on the robot (pressed, or its wire is broken)"
    faults = [e for e in rig.events if e.kind is EventKind.FAULT]
    assert [e.fault for e in faults] == [FaultCode.ESTOP]
    button = [e.message for e in rig.events if e.kind is EventKind.DEVICE_ESTOP]
    assert button[-1] == "the e-stop button on the robot is pressed (or its wire is broken)"


def test_the_latch_outlives_the_release_and_needs_the_normal_acknowledgement(rig: Rig) -> None:
    rig.arm()
    _pin(rig).drive_high()
    rig.cycle()
    _pin(rig).drive_low()  # released
    for _ in range(8):  # past the debounce (5 cycles)
        rig.cycle()
    assert rig.button() is DeviceEStopState.RELEASED
    assert rig.latched() == [FaultCode.ESTOP]
    rig.cycle(rig.cmd(m.Arm))
    assert not rig.loop.supervisor.armed
    assert rig.refusals()[-1] == (
        Refusal.FAULTS_LATCHED,
        "Arm: faults are latched: acknowledge (RECOVER) first",
    )
    rig.cycle(rig.cmd(m.Recover))
    assert rig.latched() == []
    rig.cycle(rig.cmd(m.Arm))
    assert rig.loop.supervisor.armed


def test_while_pressed_arming_and_acknowledging_are_refused_with_the_reason(rig: Rig) -> None:
    _pin(rig).drive_high()
    rig.cycle()
    assert rig.latched() == [FaultCode.ESTOP]  # pressed while disarmed: latched all the same
    for _ in range(50):  # it stays pressed
        rig.cycle(rig.cmd(m.Recover))
        rig.cycle(rig.cmd(m.Arm))
    assert not rig.loop.supervisor.armed
    assert rig.latched() == [FaultCode.ESTOP]
    refusals = rig.refusals()
    assert len(refusals) == 100
    assert set(refusals) == {
        (Refusal.DEVICE_ESTOP_PRESSED, f"Recover: {PRESSED_REFUSAL}"),
        (Refusal.DEVICE_ESTOP_PRESSED, f"Arm: {PRESSED_REFUSAL}"),
    }
    faults = [e for e in rig.events if e.kind is EventKind.FAULT]
    assert len(faults) == 1  # one alarm for the press, not one per cycle


def test_a_release_counts_only_once_it_held_for_the_debounce_time(rig: Rig) -> None:
    pin = _pin(rig)
    pin.drive_high()
    rig.cycle()
    for _ in range(3):  # contact bounce on release: closed, open, closed, …
        pin.drive_low()
        rig.cycle()
        pin.drive_high()
        rig.cycle()
        assert rig.button() is DeviceEStopState.PRESSED
    pin.drive_low()
    states = []
    for _ in range(8):
        rig.cycle()
        states.append(rig.button())
    # 9.9 ms at 2 ms a cycle: closed at the first, released from the sixth on
    assert states[:5] == [DeviceEStopState.PRESSED] * 5
    assert states[5:] == [DeviceEStopState.RELEASED] * 3
    changes = [e.message for e in rig.events if e.kind is EventKind.DEVICE_ESTOP]
    assert changes == [  # one event per change, none for the bounces
        "the e-stop button on the robot is pressed (or its wire is broken)",
        "the e-stop button on the robot is released",
    ]


def test_a_press_shorter_than_a_cycle_is_not_missed(rig: Rig) -> None:
    rig.arm()
    _pin(rig).drive_high()  # gpiozero's edge (its callback) between two cycles …
    _pin(rig).drive_low()  # … and released before the loop reads the level
    rig.cycle()
    assert not rig.loop.supervisor.armed
    assert rig.latched() == [FaultCode.ESTOP]


def test_a_broken_wire_stops_too(rig: Rig) -> None:
    rig.arm()
    _pin(rig).pull = "up"  # nothing holds the line any more: it floats to its pull-up
    rig.cycle()
    assert not rig.loop.supervisor.armed
    assert rig.latched() == [FaultCode.ESTOP]
    assert rig.button() is DeviceEStopState.PRESSED


def test_a_button_never_connected_latches_at_start_up_and_blocks_arming(pins: MockFactory) -> None:
    r = Rig(DeviceEStopConfig(pin_bcm=PIN), release_first=False)
    try:
        r.cycle()
        assert r.button() is DeviceEStopState.PRESSED
        assert r.latched() == [FaultCode.ESTOP]
        r.cycle(r.cmd(m.Arm))
        assert not r.loop.supervisor.armed
        assert r.refusals() == [(Refusal.DEVICE_ESTOP_PRESSED, f"Arm: {PRESSED_REFUSAL}")]
    finally:
        r.close()


def test_an_unreadable_input_stops_and_blocks_like_a_press(rig: Rig) -> None:
    rig.arm()
    rig.loop.device_estop.source.close()  # type: ignore[union-attr]  # gpiozero: DeviceClosed
    rig.cycle()
    assert not rig.loop.supervisor.armed
    assert rig.latched() == [FaultCode.ESTOP]
    assert rig.button() is DeviceEStopState.INPUT_FAULT
    rig.cycle(rig.cmd(m.Recover))
    assert rig.refusals()[-1] == (
        Refusal.DEVICE_ESTOP_PRESSED,
        "Recover: the device e-stop cannot be read — check its wiring, then release it",
    )


def test_the_pull_down_wiring_reads_the_other_way_round(pins: MockFactory) -> None:
    r = Rig(DeviceEStopConfig(pin_bcm=PIN, wiring=Wiring.NC_TO_3V3), release_first=False)
    try:
        assert r.pin is not None
        r.pin.drive_high()  # the closed contact holds the line at 3.3 V
        r.arm()
        assert r.button() is DeviceEStopState.RELEASED
        r.pin.drive_low()  # pressed, or the wire broke: the pull-down takes it low
        r.cycle()
        assert not r.loop.supervisor.armed
        assert r.latched() == [FaultCode.ESTOP]
    finally:
        r.close()


def test_no_button_configured_changes_nothing(pins: MockFactory) -> None:
    r = Rig(None)
    try:
        r.arm()
        for _ in range(20):
            r.cycle()
        assert r.loop.supervisor.armed
        assert r.button() is DeviceEStopState.NOT_CONFIGURED
        assert not [e for e in r.events if e.kind is EventKind.DEVICE_ESTOP]
        assert pins.pins == {}  # no pin was opened
        assert r.latched() == []
    finally:
        r.close()


def test_the_input_refuses_mock_pins_on_the_real_arm_and_a_pin_in_use(pins: MockFactory) -> None:
    config = DeviceEStopConfig(pin_bcm=PIN)
    with pytest.raises(EStopInputError, match=r"GPIO 17 would read gpiozero's mock pins"):
        open_device_estop(config, real_arm=True)
    first = GpioEStopInput(PIN)
    try:
        with pytest.raises(EStopInputError, match=r"GPIO 17 cannot be opened: .*in use"):
            GpioEStopInput(PIN)
    finally:
        first.close()


def test_a_configured_input_that_cannot_be_opened_stops_the_control_process_starting(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # No pin factory can be created (on this machine none would; the name makes it so on a Pi
    # too); the spawned control process inherits the environment.
    monkeypatch.setenv("GPIOZERO_PIN_FACTORY", "no-such-factory")
    config = ControlConfig(
        arm=SimArmConfig(channel=f"device-estop-{uuid.uuid4().hex[:10]}"),
        device_estop=DeviceEStopConfig(pin_bcm=PIN),
    )
    client = ControlClient(config)
    with pytest.raises(ControlProcessError) as info:
        client.start()
    assert str(info.value) == (
        "the control process could not start: cannot start the device e-stop input: the e-stop "
        "input on GPIO 17 cannot be opened: Unable to find pin factory 'no-such-factory' "
        "(BadPinFactory)"
    )
    assert not client.alive


def test_the_in_process_client_reports_the_button_in_its_start_event_and_snapshots(
    pins: MockFactory,
) -> None:
    config = ControlConfig(
        arm=SimArmConfig(channel=f"device-estop-{uuid.uuid4().hex[:10]}"),
        device_estop=DeviceEStopConfig(pin_bcm=PIN),
    )
    pins.pin(PIN)  # made before the input opens it: the line floats to the pull-up (pressed)
    with ControlClient(config, in_process=True) as client:
        s = client.wait_for(lambda s: s.device_estop is DeviceEStopState.PRESSED)
        assert [f.code for f in s.latched_faults] == [FaultCode.ESTOP]
        pins.pin(PIN).drive_low()
        client.wait_for(lambda s: s.device_estop is DeviceEStopState.RELEASED)
        started = [e for e in client.drain_events() if e.kind is EventKind.STARTED]
        assert "e-stop button on GPIO 17, nc_to_ground, the Pi's pull resistor, MockFactory" in (
            started[0].message
        )
