"""The device's own e-stop button, read once per control cycle (layer: backend control process).

SAFETY.md rule 7 asks for an e-stop on the device itself. The button is a normally-closed
contact on a GPIO line (:mod:`hardware.gpio_estop`); :class:`DeviceEStopMonitor` turns its
readings into a :class:`~backend.control.messages.DeviceEStopState` at the start of every cycle,
which the supervisor acts on in that same cycle (the software e-stop's path: a new press is an
``EStop`` from :data:`~backend.control.messages.DEVICE_ESTOP_SOURCE`, latched until RECOVER;
while the button stays pressed, arming and acknowledging are refused).

Each cycle reads two things, neither of which blocks: the opening edge gpiozero saw on its own
thread since the previous cycle (a press shorter than a cycle still counts) and the line's level
now (so a missed edge cannot hide a button that stays pressed). The filter is asymmetric: an
open circuit is PRESSED at once; a closed one is RELEASED only after it has stayed closed for
``debounce_s`` (contact bounce never shows as a release). A line that cannot be read is
INPUT_FAULT, treated as pressed. The time base is the cycle's start time, so tests count cycles.
"""

from __future__ import annotations

import logging
from typing import Protocol

from backend.control.config import DeviceEStopConfig
from backend.control.messages import DeviceEStopState
from hardware.gpio_estop import EStopInputError, GpioEStopInput

__all__ = ["DeviceEStopInput", "DeviceEStopMonitor", "open_device_estop"]

_log = logging.getLogger(__name__)


class DeviceEStopInput(Protocol):
    """What the monitor reads (:class:`~hardware.gpio_estop.GpioEStopInput`)."""

    @property
    def pin_bcm(self) -> int: ...

    def circuit_open(self) -> bool: ...

    def take_opening(self) -> bool: ...

    def close(self) -> None: ...


class DeviceEStopMonitor:
    """The button's state, updated once per cycle (see the module docstring).

    Args:
        config: the commissioning's device e-stop.
        source: the opened input (owned: closed by :meth:`close`).
        describe: what the start event says about the input (pin, wiring, pin factory).
    """

    def __init__(
        self, config: DeviceEStopConfig, source: DeviceEStopInput, *, describe: str = ""
    ) -> None:
        self.config = config
        self.source = source
        """The input read each cycle."""
        self.describe = describe or f"GPIO {config.pin_bcm} ({config.wiring})"
        self.state: DeviceEStopState | None = None
        """The latest state (None before the first update)."""
        self.error: str | None = None
        """Why the line could not be read (INPUT_FAULT), for the event."""
        self._closed_since_s: float | None = None

    def update(self, now_s: float) -> DeviceEStopState:
        """Read the input and return its state at ``now_s`` (cycle time, s). Never raises."""
        try:
            opened = self.source.take_opening()
            open_now = self.source.circuit_open()
        except Exception as exc:  # noqa: BLE001 - an unreadable e-stop stops the arm, never the loop
            if self.state is not DeviceEStopState.INPUT_FAULT:
                _log.error("device e-stop unreadable: %s", exc)
            self.error = str(exc) if isinstance(exc, EStopInputError) else repr(exc)
            self._closed_since_s = None
            self.state = DeviceEStopState.INPUT_FAULT
            return self.state
        self.error = None
        if opened or open_now:
            self._closed_since_s = None
            self.state = DeviceEStopState.PRESSED
        elif self.state is None:  # the first reading: no history to debounce
            self.state = DeviceEStopState.RELEASED
        elif self.state is not DeviceEStopState.RELEASED:
            if self._closed_since_s is None:
                self._closed_since_s = now_s
            if now_s - self._closed_since_s >= self.config.debounce_s:
                self.state = DeviceEStopState.RELEASED
                self._closed_since_s = None
        return self.state

    def close(self) -> None:
        """Release the input (never raises)."""
        try:
            self.source.close()
        except Exception:  # noqa: BLE001 - shutdown path: log and go on
            _log.exception("closing the device e-stop input failed")


def open_device_estop(config: DeviceEStopConfig, *, real_arm: bool) -> DeviceEStopMonitor:
    """Open the button's GPIO line through gpiozero's pin factory.

    Args:
        config: the device e-stop.
        real_arm: the arm is the real one: gpiozero's mock pins (a test's, or
            ``GPIOZERO_PIN_FACTORY=mock``) are refused.

    Raises:
        EStopInputError: the pin factory cannot be created or the pin opened (a configured
            safety input that does not work is never ignored: the control process does not
            start), or mock pins on the real arm.
    """
    source = GpioEStopInput(
        config.pin_bcm, wiring=config.wiring, internal_pull=config.internal_pull
    )
    if real_arm and source.is_mock:
        source.close()
        raise EStopInputError(
            f"the e-stop input on GPIO {config.pin_bcm} would read gpiozero's mock pins "
            "(GPIOZERO_PIN_FACTORY=mock?), not the robot's button"
        )
    pull = "the Pi's pull resistor" if config.internal_pull else "an external pull resistor"
    return DeviceEStopMonitor(
        config,
        source,
        describe=f"GPIO {config.pin_bcm}, {config.wiring}, {pull}, {source.factory_name}",
    )
