"""The ball-screw linear actuator over its serial line (layer: hardware, rig driver).

A stepper (17HS3401) behind a TB6600 micro-step driver, pulsed by an Arduino that speaks the
line protocol of ``SERIAL_PROTOCOL.md`` (the sketch: ``arduino/linear_actuator/``). This module
is the host side. It talks to any :class:`LineStream` — a ``serial.Serial`` from pyserial on the
real rig (:func:`open_serial_actuator`; **pyserial is needed on the rig PC**: it is the
optional ``rig`` extra, ``pip install -c constraints.txt -e ".[rig]"``), or
:class:`hardware.rig.serial_emulator.ArduinoActuatorEmulator`, a peer that speaks the same
protocol, in tests and dry runs.

Every command gets exactly one reply line; a reply of another shape, or none within the
stream's timeout, is a :class:`~hardware.rig.interfaces.RigProtocolError`.
"""

from __future__ import annotations

import importlib
import logging
import math
from dataclasses import dataclass
from typing import Any, Protocol

from hardware.rig.interfaces import (
    ActuatorFaultError,
    HardwareDriverMissingError,
    LinearActuator,
    RigProtocolError,
)

__all__ = [
    "PROTOCOL_VERSION",
    "ActuatorConfig",
    "ActuatorStatus",
    "LineStream",
    "SerialLinearActuator",
    "open_serial_actuator",
]

_log = logging.getLogger(__name__)

PROTOCOL_VERSION = 1

#: Fault codes of the ``POS`` reply (SERIAL_PROTOCOL.md).
FAULTS = {0: "none", 1: "limit switch", 2: "host silent (watchdog stop)", 3: "driver disabled"}


class LineStream(Protocol):
    """A byte stream with line reads: what ``serial.Serial(..., timeout=...)`` offers.

    ``readline`` returns the bytes up to and including ``b"\\n"``, or fewer (possibly none) when
    the stream's read timeout expires.
    """

    def write(self, data: bytes, /) -> int | None: ...

    def readline(self) -> bytes: ...


@dataclass(frozen=True, slots=True)
class ActuatorConfig:
    """What the Arduino reports about its axis (the ``CFG?`` reply), in SI.

    Attributes:
        steps_per_m: micro-steps per metre of carriage travel (micro-steps/rev ÷ screw lead).
        max_speed_m_per_s: the sketch's speed limit, m/s.
        accel_m_per_s2: the sketch's acceleration, m/s².
        min_position_m / max_position_m: soft travel limits about the zero, m.
    """

    steps_per_m: float
    max_speed_m_per_s: float
    accel_m_per_s2: float
    min_position_m: float
    max_position_m: float


@dataclass(frozen=True, slots=True)
class ActuatorStatus:
    """One ``POS`` reply.

    Attributes:
        position_m: carriage position, m (commanded steps: the stepper is open loop).
        moving: a move is under way.
        fault: fault code (0: none; see ``FAULTS``).
    """

    position_m: float
    moving: bool
    fault: int


class SerialLinearActuator(LinearActuator):
    """Host side of the line protocol (SERIAL_PROTOCOL.md, version 1).

    Args:
        stream: the serial line (see :class:`LineStream`); owned (closed by :meth:`close` if it
            has a ``close`` method).
        speed_m_per_s: carriage speed for the moves, m/s (capped by the sketch's limit).

    Raises:
        RigProtocolError: the peer does not answer ``PING`` with protocol version 1.
    """

    def __init__(self, stream: LineStream, *, speed_m_per_s: float = 0.010) -> None:
        self._stream = stream
        version = self._request("PING").split()
        if len(version) != 3 or version[:2] != ["PONG", "linact"] or version[2] != "1":
            raise RigProtocolError(f"not a linear actuator of protocol 1: {' '.join(version)!r}")
        self.config = self._read_config()
        self._last = ActuatorStatus(0.0, False, 0)
        self.set_speed(speed_m_per_s)
        self.enable(True)

    # ------------------------------------------------------------------ wire

    def _request(self, line: str) -> str:
        self._stream.write((line + "\n").encode("ascii"))
        raw = self._stream.readline()
        if not raw.endswith(b"\n"):
            raise RigProtocolError(f"no reply to {line!r} within the serial timeout")
        reply = raw.decode("ascii", errors="replace").strip()
        if reply.startswith("ERR"):
            raise ActuatorFaultError(f"actuator refused {line!r}: {reply}")
        return reply

    def _ok(self, line: str) -> None:
        reply = self._request(line)
        if reply != "OK":
            raise RigProtocolError(f"expected OK to {line!r}, got {reply!r}")

    def _read_config(self) -> ActuatorConfig:
        parts = self._request("CFG?").split()
        try:
            if parts[0] != "CFG" or len(parts) != 6:
                raise ValueError
            steps_per_m, v, a, lo, hi = (float(x) for x in parts[1:])
        except (ValueError, IndexError) as exc:
            raise RigProtocolError(f"malformed CFG reply {' '.join(parts)!r}") from exc
        if not steps_per_m > 0:
            raise RigProtocolError(f"steps per metre must be positive, got {steps_per_m}")
        return ActuatorConfig(
            steps_per_m=steps_per_m,
            max_speed_m_per_s=v / steps_per_m,
            accel_m_per_s2=a / steps_per_m,
            min_position_m=lo / steps_per_m,
            max_position_m=hi / steps_per_m,
        )

    # ------------------------------------------------------------------ LinearActuator

    def status(self) -> ActuatorStatus:
        """Ask the Arduino where the carriage is (``POS?``); also feeds its watchdog."""
        parts = self._request("POS?").split()
        try:
            if parts[0] != "POS" or len(parts) != 4:
                raise ValueError
            steps, moving, fault = int(parts[1]), int(parts[2]), int(parts[3])
        except (ValueError, IndexError) as exc:
            raise RigProtocolError(f"malformed POS reply {' '.join(parts)!r}") from exc
        self._last = ActuatorStatus(steps / self.config.steps_per_m, bool(moving), fault)
        if fault:
            raise ActuatorFaultError(f"actuator fault {fault} ({FAULTS.get(fault, 'unknown')})")
        return self._last

    def set_speed(self, speed_m_per_s: float) -> None:
        """Carriage speed for the next moves, m/s (> 0, capped by the sketch's limit)."""
        if not (math.isfinite(speed_m_per_s) and speed_m_per_s > 0):
            raise ValueError(f"speed must be positive, got {speed_m_per_s}")
        v = min(speed_m_per_s, self.config.max_speed_m_per_s)
        self._ok(f"SPEED {max(1, round(v * self.config.steps_per_m))}")

    def enable(self, on: bool) -> None:
        """Energise (or release) the stepper driver (``EN 1`` / ``EN 0``)."""
        self._ok(f"EN {int(on)}")

    def move_to(self, position_m: float) -> None:
        """Start an absolute move to ``position_m`` (m); returns once the Arduino accepted it."""
        cfg = self.config
        if not math.isfinite(position_m):
            raise ValueError(f"position must be finite, got {position_m}")
        if not cfg.min_position_m <= position_m <= cfg.max_position_m:
            raise ValueError(
                f"position {position_m * 1e3:.3f} mm outside the travel "
                f"{cfg.min_position_m * 1e3:.1f} ... {cfg.max_position_m * 1e3:.1f} mm"
            )
        self._ok(f"MOVE {round(position_m * cfg.steps_per_m)}")
        self._last = ActuatorStatus(self._last.position_m, True, 0)

    @property
    def position_m(self) -> float:
        """The carriage position, m (asks the Arduino)."""
        return self.status().position_m

    @property
    def moving(self) -> bool:
        """Whether the carriage is still moving (asks the Arduino)."""
        return self.status().moving

    def stop(self) -> None:
        """Decelerate to a halt. Errors are logged, not raised (it is the stop path)."""
        try:
            self._ok("STOP")
        except (RigProtocolError, ActuatorFaultError, OSError) as exc:
            _log.error("linear actuator STOP failed: %s", exc)

    def zero_here(self) -> None:
        """The current position becomes the zero (``ZERO``; refused while moving)."""
        self._ok("ZERO")

    def close(self) -> None:
        """Stop, release the driver, close the stream."""
        self.stop()
        try:
            self.enable(False)
        except (RigProtocolError, ActuatorFaultError, OSError) as exc:
            _log.warning("could not release the stepper driver: %s", exc)
        close = getattr(self._stream, "close", None)
        if callable(close):
            close()


def open_serial_actuator(
    port: str, *, baudrate: int = 115200, timeout_s: float = 0.5, speed_m_per_s: float = 0.010
) -> SerialLinearActuator:
    """Open the Arduino's serial port with pyserial and connect (real rig only).

    Raises:
        HardwareDriverMissingError: pyserial (the ``rig`` extra) is not installed.
        RigProtocolError: the peer does not speak the protocol.
    """
    try:
        serial: Any = importlib.import_module("serial")  # pyserial, untyped
    except ImportError as exc:
        raise HardwareDriverMissingError(
            "the serial linear actuator needs pyserial on the rig PC: "
            'pip install -c constraints.txt -e ".[rig]"  (the rig extra)'
        ) from exc
    # Opening the port resets an Arduino Uno; its sketch prints READY when it is listening.
    stream = serial.Serial(port, baudrate=baudrate, timeout=timeout_s)
    for _ in range(20):
        if stream.readline().strip() == b"READY":
            break
    else:
        stream.close()
        raise RigProtocolError(f"no READY from the Arduino on {port}")
    return SerialLinearActuator(stream, speed_m_per_s=speed_m_per_s)
