"""A peer that speaks the linear actuator's serial protocol (layer: hardware, rig emulator).

:class:`ArduinoActuatorEmulator` behaves like ``arduino/linear_actuator/linear_actuator.ino``
as seen over the serial line (SERIAL_PROTOCOL.md): it is a :class:`LineStream`, so
:class:`hardware.rig.serial_actuator.SerialLinearActuator` can be tested and dry-run without
pyserial or an Arduino. Motion is at constant speed (the sketch's acceleration ramps are not
modelled); time comes from an injected clock, so tests are deterministic.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

__all__ = ["ArduinoActuatorEmulator", "EmulatorConfig"]


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """The emulated sketch's constants (those of the shipped sketch by default).

    Attributes:
        steps_per_m: 400 000 (200 full steps × 8 micro-steps per rev, 4 mm lead).
        max_speed_steps_per_s: 16 000 (40 mm/s).
        accel_steps_per_s2: 80 000 (reported only).
        min_steps / max_steps: soft limits, ±40 mm.
        watchdog_s: a move stops (fault 2) after this long without a line from the host, s.
    """

    steps_per_m: int = 400_000
    max_speed_steps_per_s: int = 16_000
    accel_steps_per_s2: int = 80_000
    min_steps: int = -16_000
    max_steps: int = 16_000
    watchdog_s: float = 1.0


class ArduinoActuatorEmulator:
    """The Arduino end of the serial line, in memory.

    Args:
        config: the sketch's constants.
        clock: seconds, monotonic (inject a fake clock in tests).
        limit_switch_at_steps: a limit switch closes when the carriage reaches this position
            (steps), to test the fault path; ``None``: no switch.
    """

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        limit_switch_at_steps: int | None = None,
    ) -> None:
        self.config = config or EmulatorConfig()
        self._clock = clock
        self._limit = limit_switch_at_steps
        self._replies: deque[bytes] = deque()
        self._buffer = b""
        self.enabled = False
        self.speed_steps_per_s = 4_000
        self.fault = 0
        self._pos0 = 0.0  # position (steps) at _t0
        self._t0 = clock()
        self._target = 0.0
        self._last_line_s = clock()
        self.lines_received: list[str] = []

    # ------------------------------------------------------------------ motion

    def _position(self, now: float) -> float:
        travel = self.speed_steps_per_s * (now - self._t0)
        gap = self._target - self._pos0
        pos = self._target if abs(gap) <= travel else self._pos0 + math.copysign(travel, gap)
        if self._limit is not None and _crossed(self._pos0, pos, self._limit):
            self._halt_at(float(self._limit), now, fault=1)
            return float(self._limit)
        return pos

    def _halt_at(self, pos: float, now: float, *, fault: int = 0) -> None:
        self._pos0 = self._target = pos
        self._t0 = now
        if fault:
            self.fault = fault

    def _update(self, now: float) -> float:
        pos = self._position(now)
        moving = pos != self._target
        if moving and now - self._last_line_s > self.config.watchdog_s:
            # the sketch checks its watchdog continuously; stop where it would have
            t_stop = self._last_line_s + self.config.watchdog_s
            self._halt_at(round(self._position(t_stop)), now, fault=2)
            return self._pos0
        return pos

    # ------------------------------------------------------------------ LineStream

    def write(self, data: bytes, /) -> int:
        """Receive bytes from the host; each complete line is executed at once."""
        self._buffer += data
        while b"\n" in self._buffer:
            raw, self._buffer = self._buffer.split(b"\n", 1)
            line = raw.decode("ascii", errors="replace").strip()
            if line:
                self._replies.append((self._execute(line) + "\n").encode("ascii"))
        return len(data)

    def readline(self) -> bytes:
        """The next reply line, or ``b""`` (a read timeout) when there is none."""
        return self._replies.popleft() if self._replies else b""

    # ------------------------------------------------------------------ commands

    def _execute(self, line: str) -> str:
        now = self._clock()
        pos = self._update(now)
        self._last_line_s = now
        self.lines_received.append(line)
        cmd, *args = line.split()
        cfg = self.config
        if cmd == "PING" and not args:
            return "PONG linact 1"
        if cmd == "CFG?" and not args:
            return (
                f"CFG {cfg.steps_per_m} {cfg.max_speed_steps_per_s} {cfg.accel_steps_per_s2} "
                f"{cfg.min_steps} {cfg.max_steps}"
            )
        if cmd == "POS?" and not args:
            return f"POS {round(pos)} {int(pos != self._target)} {self.fault}"
        if cmd == "STOP" and not args:
            self._halt_at(round(pos), now)
            return "OK"
        if cmd in ("MOVE", "SPEED", "EN") and len(args) == 1:
            try:
                value = int(args[0])
            except ValueError:
                return f"ERR ARG {args[0]}"
            return self._set(cmd, value, pos, now)
        if cmd == "ZERO" and not args:
            if pos != self._target:
                return "ERR MOVING"
            self._halt_at(0.0, now)
            self.fault = 0
            return "OK"
        return f"ERR UNKNOWN {cmd}"

    def _set(self, cmd: str, value: int, pos: float, now: float) -> str:
        cfg = self.config
        if cmd == "EN":
            if value not in (0, 1):
                return f"ERR ARG {value}"
            self.enabled = bool(value)
            if not self.enabled:
                self._halt_at(round(pos), now)
            return "OK"
        if cmd == "SPEED":
            if not 1 <= value <= cfg.max_speed_steps_per_s:
                return f"ERR RANGE {value}"
            self._pos0, self._t0 = pos, now
            self.speed_steps_per_s = value
            return "OK"
        if not self.enabled:
            return "ERR DISABLED"
        if not cfg.min_steps <= value <= cfg.max_steps:
            return f"ERR RANGE {value}"
        self.fault = 0
        self._pos0, self._t0, self._target = pos, now, float(value)
        return "OK"


def _crossed(a: float, b: float, at: float) -> bool:
    return min(a, b) <= at <= max(a, b) and a != at
