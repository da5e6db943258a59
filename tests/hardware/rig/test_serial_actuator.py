"""The serial linear actuator against a peer that speaks the protocol (no pyserial needed)."""

from __future__ import annotations

import sys

import pytest

from hardware.rig import (
    ActuatorFaultError,
    HardwareDriverMissingError,
    RigProtocolError,
    SerialLinearActuator,
    open_serial_actuator,
)
from hardware.rig.serial_emulator import ArduinoActuatorEmulator


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def connect(**kwargs: object) -> tuple[SerialLinearActuator, ArduinoActuatorEmulator, FakeClock]:
    clock = FakeClock()
    peer = ArduinoActuatorEmulator(clock=clock, **kwargs)  # type: ignore[arg-type]
    return SerialLinearActuator(peer, speed_m_per_s=0.010), peer, clock


def test_handshake_reads_config_sets_speed_and_enables() -> None:
    act, peer, _ = connect()
    assert peer.lines_received == ["PING", "CFG?", "SPEED 4000", "EN 1"]
    assert act.config.steps_per_m == 400_000
    assert act.config.max_speed_m_per_s == pytest.approx(0.040)
    assert act.config.max_position_m == pytest.approx(0.040)
    assert peer.enabled


def test_move_runs_in_the_background_at_the_set_speed() -> None:
    act, peer, clock = connect()
    act.move_to(0.002)  # 800 steps at 4000 steps/s: 0.2 s
    assert peer.lines_received[-1] == "MOVE 800"
    clock.t += 0.1
    status = act.status()
    assert status.moving
    assert status.position_m == pytest.approx(0.001)
    clock.t += 0.15
    assert not act.moving
    assert act.position_m == pytest.approx(0.002)


def test_negative_moves_stop_and_zero() -> None:
    act, _, clock = connect()
    act.move_to(-0.010)
    clock.t += 0.5
    act.stop()
    assert act.position_m == pytest.approx(-0.005)
    assert not act.moving
    act.zero_here()
    assert act.position_m == 0.0


def test_zero_is_refused_while_moving() -> None:
    act, _, clock = connect()
    act.move_to(0.010)
    clock.t += 0.1
    with pytest.raises(ActuatorFaultError, match="ERR MOVING"):
        act.zero_here()


def test_out_of_travel_targets_are_refused_on_the_host() -> None:
    act, peer, _ = connect()
    n = len(peer.lines_received)
    with pytest.raises(ValueError, match="outside the travel"):
        act.move_to(0.050)
    with pytest.raises(ValueError, match="finite"):
        act.move_to(float("nan"))
    assert len(peer.lines_received) == n  # nothing was sent


def test_limit_switch_becomes_a_fault() -> None:
    act, _, clock = connect(limit_switch_at_steps=2000)
    act.move_to(0.010)
    clock.t += 2.0
    with pytest.raises(ActuatorFaultError, match="limit switch"):
        act.status()


def test_watchdog_stops_a_move_when_the_host_goes_silent() -> None:
    act, _, clock = connect()
    act.move_to(0.030)
    clock.t += 2.0  # no line for 2 s: the sketch stopped after 1 s at 4 mm
    with pytest.raises(ActuatorFaultError, match="watchdog"):
        act.status()


def test_a_peer_of_another_protocol_is_refused() -> None:
    class Wrong:
        def write(self, data: bytes, /) -> int:
            return len(data)

        def readline(self) -> bytes:
            return b"HELLO 2\n"

    with pytest.raises(RigProtocolError, match="not a linear actuator"):
        SerialLinearActuator(Wrong())


def test_a_silent_peer_is_a_protocol_error() -> None:
    class Silent:
        def write(self, data: bytes, /) -> int:
            return len(data)

        def readline(self) -> bytes:
            return b""

    with pytest.raises(RigProtocolError, match="no reply"):
        SerialLinearActuator(Silent())


def test_unknown_commands_get_an_error_line() -> None:
    peer = ArduinoActuatorEmulator(clock=FakeClock())
    peer.write(b"FLY 3\nMOVE x\n")
    assert peer.readline() == b"ERR UNKNOWN FLY\n"
    assert peer.readline() == b"ERR ARG x\n"
    assert peer.readline() == b""


def test_close_stops_and_releases_the_driver() -> None:
    act, peer, _ = connect()
    act.close()
    assert peer.lines_received[-2:] == ["STOP", "EN 0"]
    assert not peer.enabled


def test_open_serial_actuator_without_pyserial_says_what_is_missing(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # pyserial is an optional extra: whether or not it is installed here, without it the
    # error names it (None in sys.modules makes its import fail).
    monkeypatch.setitem(sys.modules, "serial", None)
    with pytest.raises(HardwareDriverMissingError, match="pyserial"):
        open_serial_actuator("/dev/ttyACM0")
